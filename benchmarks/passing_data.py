"""Table III on the training data: do ETH/UCY pedestrians pass behind others more than the
shortest class does, and does the network's choice follow them?

    python -m benchmarks.passing_data --out DIR [--scenes eth hotel univ zara1 zara2]
        [--per-scene 1500] [--weights loo|all] [--seed 0]

For each scene, a random subset of its full-window problems (each pedestrian in turn plays the
robot, 4.8 s ahead at 0.4 s, as in training) is planned with the training preset. Among the
problems with more than one class, three paths are classified against every neighbour's recorded
future with Table III's rules (`shine_sim.evaluation.metrics.path_passing`, encounter radius 2 m):
the human's own
future, the class of lowest J_len (Guidance-MPCC's choice) and the class of lowest network cost
(SHINE's choice; by default the leave-one-out checkpoint that never saw the scene). Rows give the
fraction passed behind ("after") with its 95% Wilson interval, pooled and split by the encounter's
geometry: the angle between the two displacements over the window (same direction < 30 degrees,
head-on > 150 degrees, crossing in between; standing: the neighbour moves less than
min_pedestrian_speed). Two more rows keep only the encounters where two choices differ in
class on that neighbour (human vs J_len, network vs J_len): there the behind fraction is the
preference itself (0.5: none). The windows of one pedestrian overlap (one problem per frame), so
its encounters repeat across problems: beside the Wilson interval over encounters, each fraction
gets a cluster-robust interval over the ego pedestrians (recording, track id), which counts each
person once. Writes DIR/passing_data.json (after every scene),
DIR/passing_data.md and the bar chart DIR/passing_data.png (pooled rows).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report

SOURCES = ("human", "J_len", "network")
GEOMETRIES = ("all", "crossing", "head-on", "same direction", "standing")
#: Encounters where two choices pass the neighbour in different classes (H values differ).
DISAGREEMENTS = ("human != J_len", "network != J_len")


def encounter_geometry(human_future, neighbour_future, min_speed: float, dt: float):
    """Geometry masks (B, M) bool per GEOMETRIES name from futures (B, T+1, 2), (B, M, T+1, 2)."""
    import numpy as np

    hv = human_future[:, -1] - human_future[:, 0]
    nv = neighbour_future[:, :, -1] - neighbour_future[:, :, 0]
    norm_h = np.linalg.norm(hv, axis=-1)[:, None]
    norm_n = np.linalg.norm(nv, axis=-1)
    cos = np.sum(hv[:, None] * nv, -1) / np.maximum(norm_h * norm_n, 1e-9)
    moving = norm_n >= min_speed * dt * (human_future.shape[1] - 1)
    limit = np.cos(np.pi / 6)
    return {"all": np.ones_like(moving), "crossing": moving & (np.abs(cos) <= limit),
            "head-on": moving & (cos < -limit), "same direction": moving & (cos > limit),
            "standing": ~moving}


def per_problem(problems, candidates, costs, config, dt: float) -> dict:
    """{source: {geometry: (behind (B,), encounters (B,))}} int counts of each problem (only
    the multi-class problems count)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from shine_sim.evaluation.metrics import path_passing

    multi = candidates.valid.sum(-1) > 1
    rows = np.arange(len(multi))
    chosen = {"J_len": np.argmin(np.where(candidates.valid, candidates.length, np.inf), -1),
              "network": np.argmin(np.where(candidates.valid, costs, np.inf), -1)}
    paths = {"human": problems.robot_future}
    paths.update({k: candidates.paths[rows, i] for k, i in chosen.items()})
    classify = jax.jit(jax.vmap(lambda p, o, m: path_passing(p, o, m, dt, config=config)))
    geometry = encounter_geometry(problems.robot_future, problems.neighbour_future,
                                  config.min_pedestrian_speed, dt)
    h_len = candidates.h[rows, chosen["J_len"]]
    geometry["human != J_len"] = candidates.human_h != h_len
    geometry["network != J_len"] = candidates.h[rows, chosen["network"]] != h_len
    out = {}
    for source, path in paths.items():
        r = classify(jnp.asarray(path), jnp.asarray(problems.neighbour_future),
                     jnp.asarray(problems.neighbour_mask))
        enc = np.asarray(r["encountered"]) & multi[:, None]
        after = np.asarray(r["after"])
        out[source] = {g: ((enc & m & after).sum(-1), (enc & m).sum(-1))
                       for g, m in geometry.items()}
    return out


def scene_counts(problems, candidates, costs, config, dt: float) -> dict:
    """{source: {geometry: [behind, encounters]}} over the multi-class problems of one scene."""
    return {s: {g: [int(k.sum()), int(n.sum())] for g, (k, n) in per.items()}
            for s, per in per_problem(problems, candidates, costs, config, dt).items()}


def clustered(counts: dict, clusters) -> dict:
    """{source: {geometry: [behind, encounters] per cluster (2, C)}}: the per-problem counts of
    per_problem summed within each cluster (clusters (B,): e.g. the ego pedestrian's track, so
    that the overlapping windows of one person and the encounters they share count as one
    sample in the interval)."""
    import numpy as np

    _, index = np.unique(np.asarray(clusters), return_inverse=True, axis=0)
    index = index.reshape(-1)
    c = int(index.max()) + 1 if index.size else 0
    return {s: {g: np.stack([np.bincount(index, k, c), np.bincount(index, n, c)])
                for g, (k, n) in per.items()} for s, per in counts.items()}


def clustered_intervals(per_cluster: dict) -> dict:
    """{source: {geometry: {"after", "ci95", "clusters"}}}: the pooled fraction behind with the
    cluster-robust interval (shine_sim.evaluation.stats.ratio_interval over the clusters)."""
    import math

    from shine_sim.evaluation.stats import ratio_interval

    out = {}
    for s, per in per_cluster.items():
        out[s] = {}
        for g, kn in per.items():
            used = kn[1] > 0
            value, (lo, hi) = ratio_interval(kn[0][used], kn[1][used])
            ok = not math.isnan(value)
            out[s][g] = {"after": value if ok else None, "clusters": int(used.sum()),
                         "ci95": ([max(0.0, lo), min(1.0, hi)]
                                  if ok and not math.isnan(lo) else None)}
    return out


def fractions(counts: dict) -> dict:
    """{source: {geometry: {"after", "ci95", "n"}}} from scene_counts' [behind, n] pairs."""
    from shine_sim.evaluation.stats import wilson_interval

    def one(k, n):
        return {"after": k / n if n else None, "n": n,
                "ci95": list(wilson_interval(k, n)) if n else None}

    return {s: {g: one(k, n) for g, (k, n) in per.items()} for s, per in counts.items()}


def markdown(report: dict) -> str:
    lines = ["| scene | geometry | " + " | ".join(f"{s} behind" for s in SOURCES) + " |",
             "|---|---|" + "---|" * len(SOURCES)]
    for scene, per in [*report["scenes"].items(), ("pooled", report["pooled"])]:
        for g in GEOMETRIES + DISAGREEMENTS:
            cells = []
            for s in SOURCES:
                e = per[s][g]
                cells.append("-" if e["after"] is None else
                             f"{e['after']:.3f} [{e['ci95'][0]:.3f}, {e['ci95'][1]:.3f}] "
                             f"(n={e['n']})")
            lines.append(f"| {scene} | {g} | " + " | ".join(cells) + " |")
    pooled = report.get("pooled_clustered")
    if pooled:
        lines += ["", "Pooled, the interval clustered by the ego pedestrian (each person's "
                  "overlapping windows, and the encounters they share, one sample; "
                  "cluster-robust ratio interval):", "",
                  "| geometry | " + " | ".join(f"{s} behind" for s in SOURCES) + " |",
                  "|---|" + "---|" * len(SOURCES)]
        for g in GEOMETRIES + DISAGREEMENTS:
            cells = []
            for s in SOURCES:
                e = pooled[s][g]
                cells.append("-" if e["after"] is None or e["ci95"] is None else
                             f"{e['after']:.3f} [{e['ci95'][0]:.3f}, {e['ci95'][1]:.3f}] "
                             f"({e['clusters']} people)")
            lines.append(f"| {g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.passing_data", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="report directory")
    p.add_argument("--scenes", nargs="+", default=["eth", "hotel", "univ", "zara1", "zara2"],
                   help="ETH/UCY scenes (default: all five)")
    p.add_argument("--per-scene", type=int, default=1500, help="problems per scene (random subset)")
    p.add_argument("--weights", choices=("loo", "all"), default="loo",
                   help="loo: each scene's leave-one-out checkpoint (default); all: the "
                        "all-scene checkpoint the planner ships with")
    p.add_argument("--seed", type=int, default=0, help="problem subset and guidance sampling")
    p.add_argument("--chunk", type=int, default=256, help="problems per jitted guidance call")
    p.add_argument("--data-dir", default=None, help="ETH/UCY directory (default: SHINE_DATA)")
    add_config_arguments(p)  # metrics.*: the passing frame; candidates.*: the generator
    args = p.parse_args(argv)
    if args.per_scene < 1:
        p.error("--per-scene must be at least 1")
    from shine_cli.config import offline_base

    tree = resolve(args, offline_base())

    import jax
    import numpy as np
    from tqdm import tqdm

    from shine_jax import checkpoint
    from shine_jax.errors import ShineError
    from shine_sim.evaluation.figures import passing_bars
    from shine_train import candidates as cand
    from shine_train import eth_ucy, fit

    config = tree.metrics
    guidance_config = tree.candidates.guidance()
    dt = guidance_config.dt
    try:
        splits = {s: eth_ucy.leave_one_out(s) for s in args.scenes}  # checks the names
        weights = {s: checkpoint.load_shipped(s if args.weights == "loo" else "all")
                   for s in args.scenes}
    except ShineError as e:
        raise SystemExit(f"error: {e}") from None

    report = {"device": jax.devices()[0].device_kind, "weights": args.weights,
              "per_scene": args.per_scene, "seed": args.seed, "config": config_dict(tree),
              "scenes": {}}
    pooled = {s: {g: [0, 0] for g in GEOMETRIES + DISAGREEMENTS} for s in SOURCES}
    pooled_clusters = []
    for scene in tqdm(args.scenes, desc="scenes", unit="scene"):
        try:
            probs = fit.load_problems(splits[scene].test, args.data_dir,
                                      args.per_scene, seed=args.seed)
        except ShineError as e:
            raise SystemExit(f"error: {e}") from None
        c = cand.generate(jax.random.PRNGKey(args.seed), probs, guidance_config,
                          chunk=min(args.chunk, len(probs)), keep_paths=True)
        params, net_config, _ = weights[scene]
        costs = fit.predict(params, probs, c, net_config, batch=min(512, len(probs)))
        each = per_problem(probs, c, np.asarray(costs), config, dt)
        counts = {s: {g: [int(k.sum()), int(n.sum())] for g, (k, n) in per.items()}
                  for s, per in each.items()}
        # The clusters: the ego pedestrian (recording, track id); its windows overlap.
        ego = [f"{scene}/{r}/{t}" for r, t in np.asarray(probs.source)[:, [0, 2]]]
        by_ego = clustered(each, ego)
        pooled_clusters.append(by_ego)
        for s in SOURCES:
            for g in GEOMETRIES + DISAGREEMENTS:
                pooled[s][g][0] += counts[s][g][0]
                pooled[s][g][1] += counts[s][g][1]
        report["scenes"][scene] = fractions(counts)
        report["scenes_clustered"] = report.get("scenes_clustered", {})
        report["scenes_clustered"][scene] = clustered_intervals(by_ego)
        report["pooled"] = fractions(pooled)
        report["pooled_clustered"] = clustered_intervals(
            {s: {g: np.concatenate([pc[s][g] for pc in pooled_clusters], 1)
                 for g in GEOMETRIES + DISAGREEMENTS} for s in SOURCES})
        report["multi_class_problems"] = report.get("multi_class_problems", 0) + int(
            (c.valid.sum(-1) > 1).sum())
        write_report(args.out, "passing_data.json", report)
    table = markdown(report)
    from shine_jax.atomic import write_text

    write_text(args.out / "passing_data.md", table)
    figure = passing_bars(report["pooled"], args.out / "passing_data.png",
                          f"ETH/UCY, pooled over {', '.join(args.scenes)}: who passes behind")
    print(table)
    print(f"wrote {args.out / 'passing_data.md'} and {figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
