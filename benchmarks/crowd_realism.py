"""Crowd realism: how close our corridor's Social Force pedestrians pass each other, and how fast
they walk, against the ETH/UCY recordings.

    python -m benchmarks.crowd_realism --out DIR [--episodes 200] [--seed 0] [--radius 3]
        [--search] [--data-dir DIR] [--set KEY=VALUE] [--config FILE]

Encounter (the same definition on both sides): two pedestrians present in the same frames, their
minimum centre distance over those frames, kept when it is below `--radius` (3 m). Both are
sampled at ETH/UCY's 2.5 Hz (the corridor's 20 Hz positions every 8th step), since a coarser
sampling raises a minimum. Walking speed: |p(t + 0.4 s) - p(t)| / 0.4 s over consecutive frames
of a track. ETH/UCY: every file of the five evaluation scenes (eth, hotel, univ, zara1, zara2).
Corridor: `--episodes` seeded corridor crowds (env.social_force with the corridor's walls, the
crowd alone: no robot) over env.timeout_steps; a pedestrian counts as present while inside the
walls' x range and not yet within stop_radius of its goal (arrived pedestrians stand still).

Reported: the two-sample Kolmogorov-Smirnov statistic (largest CDF gap) of the minimum distances
and of the speeds, quantiles, and with `--search` a grid over the crowd's strength A, range B
and anisotropy lambda (the calibrated preset, configs/crowd_calibrated.toml and
`SocialForceConfig.calibrated()`, is the grid's best). Writes DIR/crowd_realism.json (with
"config") and DIR/crowd_realism.png (CDFs of both quantities).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time
from pathlib import Path

import numpy as np

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report

STRIDE = 8  # control steps (0.05 s) per ETH/UCY frame (0.4 s)
QUANTILES = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9)
#: The calibration grid (--search): strength A m/s^2, range B m, anisotropy lambda.
GRID = {"strength": (3.0, 4.0, 5.0, 6.0, 8.0), "range": (0.5, 0.75, 1.0, 1.25),
        "anisotropy_lambda": (0.7, 0.4)}


def encounters(positions: np.ndarray, present: np.ndarray, *, radius: float = 3.0,
               min_speed: float = 0.3, dt: float = 0.4) -> dict:
    """Every pair present together whose minimum centre distance is below radius.

    positions (T, P, 2) m, present (T, P) bool, dt s between frames. A pair counts once
    (i < j). Returns {"distance": (K,) m, the minimum over the frames where both are present;
    "cos": (K,) cosine between the two displacements from the first to the last common frame;
    "moving": (K,) bool, both moved at >= min_speed m/s on average over those frames}.
    """
    t_len, n = present.shape
    best = np.full((n, n), np.inf)
    first = np.full((n, n), -1)
    last = np.full((n, n), -1)
    for t in range(t_len):
        idx = np.flatnonzero(present[t])
        if len(idx) < 2:
            continue
        p = positions[t, idx].astype(np.float64)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        sub = np.ix_(idx, idx)
        best[sub] = np.minimum(best[sub], d)
        first[sub] = np.where(first[sub] < 0, t, first[sub])
        last[sub] = t
    i, j = np.triu_indices(n, 1)
    keep = best[i, j] < radius
    i, j = i[keep], j[keep]
    t0, t1 = first[i, j], last[i, j]
    pos = positions.astype(np.float64)
    di, dj = pos[t1, i] - pos[t0, i], pos[t1, j] - pos[t0, j]
    ni, nj = np.linalg.norm(di, axis=-1), np.linalg.norm(dj, axis=-1)
    span = np.maximum(t1 - t0, 1) * dt
    moving = (t1 > t0) & (ni / span >= min_speed) & (nj / span >= min_speed)
    cos = np.sum(di * dj, -1) / np.maximum(ni * nj, 1e-12)
    return {"distance": best[i, j], "cos": cos, "moving": moving}


def encounter_min_distances(positions: np.ndarray, present: np.ndarray, *,
                            radius: float = 3.0) -> np.ndarray:
    """Minimum centre distance (K,) m of every pair present together, kept below radius
    (positions (T, P, 2) m, present (T, P) bool); `encounters` without the geometry."""
    return encounters(positions, present, radius=radius)["distance"]


#: Encounter geometries: the angle between the two displacements (as benchmarks.passing_data).
HEAD_ON_COS = -np.cos(np.pi / 6)  # opposite within 30 degrees
SAME_COS = np.cos(np.pi / 6)
MOVING_SPEED = 0.3  # m/s: slower samples and pairs count as standing


def geometry_masks(enc: dict) -> dict[str, np.ndarray]:
    """{"all", "head-on", "crossing", "same direction"} masks over encounters (moving ones for
    the last three)."""
    cos, moving = enc["cos"], enc["moving"]
    return {"all": np.ones_like(moving), "head-on": moving & (cos < HEAD_ON_COS),
            "same direction": moving & (cos > SAME_COS),
            "crossing": moving & (cos >= HEAD_ON_COS) & (cos <= SAME_COS)}


def walking_speeds(positions: np.ndarray, present: np.ndarray, dt: float) -> np.ndarray:
    """|p(t + 1) - p(t)| / dt for every track present in consecutive frames; (K,) m/s.

    positions (T, P, 2) m, present (T, P) bool, dt s between frames.
    """
    both = present[1:] & present[:-1]
    step = np.linalg.norm(positions[1:].astype(np.float64) - positions[:-1], axis=-1)
    return step[both] / dt


def ks_statistic(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: sup |F_a - F_b| over the pooled sample."""
    a, b = np.sort(np.asarray(a, float)), np.sort(np.asarray(b, float))
    x = np.concatenate([a, b])
    fa = np.searchsorted(a, x, side="right") / len(a)
    fb = np.searchsorted(b, x, side="right") / len(b)
    return float(np.max(np.abs(fa - fb)))


def summary(values: np.ndarray) -> dict:
    """n, mean and QUANTILES of a sample."""
    values = np.asarray(values, float)
    return {"n": int(len(values)), "mean": float(values.mean()),
            "quantiles": {str(q): float(np.quantile(values, q)) for q in QUANTILES}}


def _pool(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def eth_ucy_samples(data_dir=None, *, radius: float = 3.0) -> dict:
    """{"encounters": encounters() pooled, "speeds"} over the files of the five evaluation
    scenes, and the same per scene under "per_scene"."""
    from shine_train import eth_ucy

    per_scene = {}
    for scene in eth_ucy.SCENES:
        recs = eth_ucy.load_scene(scene, data_dir)
        per_scene[scene] = {
            "encounters": _pool([encounters(r.positions, r.present, radius=radius,
                                            dt=eth_ucy.DT) for r in recs]),
            "speeds": np.concatenate([walking_speeds(r.positions, r.present, eth_ucy.DT)
                                      for r in recs])}
    return {"encounters": _pool([v["encounters"] for v in per_scene.values()]),
            "speeds": np.concatenate([v["speeds"] for v in per_scene.values()]),
            "per_scene": per_scene}


def corridor_tracks(sf_config, *, episodes: int, seed: int, n_peds: int, steps: int):
    """Corridor crowds without a robot: positions (E, T//STRIDE + 1, P, 2) at 2.5 Hz, present
    (same without the last axis) and goals (E, P, 2)."""
    import jax

    from shine_sim import scenarios
    from shine_sim import social_force as sf

    keys = scenarios.episode_keys(seed, episodes)
    scen = jax.vmap(lambda k: scenarios.corridor(k, n_peds))(keys)
    config = scen.social_force_config(sf_config)
    run = jax.jit(jax.vmap(lambda s: sf.rollout(s, None, None, config=config, n_steps=steps)[1]))
    traj = np.asarray(run(scen.crowd))[:, ::STRIDE]
    goals = np.asarray(scen.crowd.goals)
    x0, x1 = min(w[0] for w in config.walls), max(w[2] for w in config.walls)
    inside = (traj[..., 0] >= x0) & (traj[..., 0] <= x1)
    arrived = np.linalg.norm(traj - goals[:, None], axis=-1) < config.stop_radius
    return traj, inside & ~arrived, goals


def corridor_samples(sf_config, *, episodes: int, seed: int, n_peds: int, steps: int,
                     radius: float = 3.0) -> dict:
    """{"encounters", "speeds"} of the corridor crowd under sf_config (see the module doc)."""
    traj, present, _ = corridor_tracks(sf_config, episodes=episodes, seed=seed, n_peds=n_peds,
                                       steps=steps)
    dt = STRIDE * sf_config.dt
    return {"encounters": _pool([encounters(traj[e], present[e], radius=radius, dt=dt)
                                 for e in range(len(traj))]),
            "speeds": np.concatenate([walking_speeds(traj[e], present[e], dt)
                                      for e in range(len(traj))])}


def compare(ours: dict, data: dict) -> dict:
    """KS statistics of ours against data: minimum distances per geometry (GEOMETRIES with
    encounters on both sides), speeds (all samples and moving ones); the summaries of ours;
    "objective": the larger of the "all" and "head-on" distance statistics (the calibration's
    target)."""
    g_ours, g_data = geometry_masks(ours["encounters"]), geometry_masks(data["encounters"])
    d_ours, d_data = ours["encounters"]["distance"], data["encounters"]["distance"]
    ks = {g: ks_statistic(d_ours[m], d_data[g_data[g]]) for g, m in g_ours.items()
          if m.sum() and g_data[g].sum()}
    walking = lambda v: v[v >= MOVING_SPEED]
    return {"ks_distance": ks, "objective": max(ks["all"], ks["head-on"]),
            "ks_speed": ks_statistic(ours["speeds"], data["speeds"]),
            "ks_walking_speed": ks_statistic(walking(ours["speeds"]), walking(data["speeds"])),
            "distances": {g: summary(d_ours[m]) for g, m in g_ours.items() if m.sum()},
            "speeds": summary(ours["speeds"]),
            "walking_speeds": summary(walking(ours["speeds"]))}


def data_summary(data: dict) -> dict:
    g = geometry_masks(data["encounters"])
    d = data["encounters"]["distance"]
    return {"distances": {k: summary(d[m]) for k, m in g.items() if m.sum()},
            "speeds": summary(data["speeds"]),
            "walking_speeds": summary(data["speeds"][data["speeds"] >= MOVING_SPEED])}


def search(base, data: dict, *, episodes: int, seed: int, n_peds: int, steps: int,
           radius: float) -> list[dict]:
    """Every GRID point: its parameters and KS statistics, best (lowest objective) first."""
    rows = []
    names = list(GRID)
    for values in itertools.product(*(GRID[k] for k in names)):
        params = dict(zip(names, values, strict=True))
        cfg = dataclasses.replace(base, **params)
        r = compare(corridor_samples(cfg, episodes=episodes, seed=seed, n_peds=n_peds,
                                     steps=steps, radius=radius), data)
        rows.append({**params, "objective": r["objective"], "ks_distance": r["ks_distance"],
                     "ks_walking_speed": r["ks_walking_speed"],
                     "median_head_on": r["distances"]["head-on"]["quantiles"]["0.5"]})
        print(f"  {params}: objective {r['objective']:.3f} (all {r['ks_distance']['all']:.3f}, "
              f"head-on {r['ks_distance']['head-on']:.3f}), walking speed "
              f"{r['ks_walking_speed']:.3f}", flush=True)
    return sorted(rows, key=lambda r: r["objective"])


def plot(path: Path, data: dict, crowds: dict[str, dict], radius: float) -> None:
    """CDFs: minimum distance (all encounters, head-on ones) and walking speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    panels = (("all", "minimum distance, all encounters (m)"),
              ("head-on", "minimum distance, head-on encounters (m)"),
              ("speed", "walking speed, moving samples (m/s)"))
    for ax, (key, label) in zip(axes, panels, strict=True):
        for name, sample in [("ETH/UCY", data)] + list(crowds.items()):
            if key == "speed":
                x = sample["speeds"][sample["speeds"] >= MOVING_SPEED]
            else:
                x = sample["encounters"]["distance"][geometry_masks(sample["encounters"])[key]]
            x = np.sort(x)
            ax.plot(x, np.arange(1, len(x) + 1) / len(x), label=f"{name} (n={len(x)})")
        ax.set_xlabel(label)
        ax.set_ylabel("CDF")
        ax.grid(alpha=0.3)
        ax.set_xlim(0, radius if key != "speed" else 2.5)
        ax.legend(fontsize=7)
    fig.suptitle("Pedestrian-pedestrian encounters: corridor crowd (no robot) vs ETH/UCY, 2.5 Hz")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/crowd_realism"))
    parser.add_argument("--episodes", type=int, default=200, help="corridor crowds (200)")
    parser.add_argument("--search-episodes", type=int, default=100,
                        help="corridor crowds per grid point of --search (100)")
    parser.add_argument("--seed", type=int, default=None, help="seed (the tree's, 0)")
    parser.add_argument("--radius", type=float, default=3.0, help="encounter radius m (3)")
    parser.add_argument("--search", action="store_true", help="run the calibration grid")
    parser.add_argument("--data-dir", default=None, help="ETH/UCY directory ($SHINE_DATA)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    tree = resolve(args, values={"seed": args.seed})
    from shine_sim import social_force as sf

    start = time.perf_counter()
    data = eth_ucy_samples(args.data_dir, radius=args.radius)
    run = dict(seed=tree.seed, n_peds=tree.pedestrians, steps=tree.env.timeout_steps,
               radius=args.radius)
    crowds = {"this tree's crowd": corridor_samples(tree.env.social_force,
                                                    episodes=args.episodes, **run)}
    calibrated = sf.SocialForceConfig.calibrated(dt=tree.env.control_dt)
    for name, cfg in (("reference crowd", sf.SocialForceConfig(dt=tree.env.control_dt)),
                      ("calibrated preset", calibrated)):
        if tree.env.social_force != cfg:
            crowds[name] = corridor_samples(cfg, episodes=args.episodes, **run)
    report = {
        "config": config_dict(tree), "episodes": args.episodes, "radius": args.radius,
        "stride": STRIDE, "moving_speed": MOVING_SPEED,
        "eth_ucy": {**data_summary(data),
                    "per_scene": {k: data_summary(v) for k, v in data["per_scene"].items()}},
        "crowds": {k: compare(v, data) for k, v in crowds.items()},
    }
    for name, r in report["crowds"].items():
        ks = r["ks_distance"]
        print(f"{name}: KS distance all {ks['all']:.3f}, head-on {ks['head-on']:.3f}; KS "
              f"walking speed {r['ks_walking_speed']:.3f}; median head-on "
              f"{r['distances']['head-on']['quantiles']['0.5']:.2f} m (ETH/UCY "
              f"{report['eth_ucy']['distances']['head-on']['quantiles']['0.5']:.2f} m)")
    if args.search:
        report["search"] = {"grid": {k: list(v) for k, v in GRID.items()},
                            "episodes": args.search_episodes, "objective":
                            "max(KS all encounters, KS head-on encounters)",
                            "rows": search(tree.env.social_force, data,
                                           episodes=args.search_episodes, **run)}
        print(f"best: {report['search']['rows'][0]}")
    report["wall_s"] = time.perf_counter() - start
    write_report(args.out, "crowd_realism.json", report)
    plot(args.out / "crowd_realism.png", data, crowds, args.radius)


if __name__ == "__main__":
    main()
