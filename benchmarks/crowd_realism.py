"""Crowd realism: how close our corridor's Social Force pedestrians pass each other, and how fast
they walk, against the ETH/UCY recordings.

    python -m benchmarks.crowd_realism --out DIR [--episodes 200] [--seed 0] [--radius 3]
        [--search [--search-episodes 100] [--search-chunk 50] [--robot-outcomes 3]
         [--robot-episodes 256]
         [--robot-planners shine,gmpcc,lmpcc] [--robot-parallel N]]
        [--data-dir DIR] [--set KEY=VALUE] [--config FILE]

Encounter (the same definition on both sides): two pedestrians present in the same frames, their
minimum centre distance over those frames, kept when it is below `--radius` (3 m). Both are
sampled at ETH/UCY's 2.5 Hz (the corridor's 20 Hz positions every 8th step), since a coarser
sampling raises a minimum. Walking speed: |p(t + 0.4 s) - p(t)| / 0.4 s over consecutive frames
of a track; "walking" samples are those >= MOVING_SPEED (0.3 m/s; ETH/UCY's median 0.98 m/s).
ETH/UCY: every file of the five evaluation scenes (eth, hotel, univ, zara1, zara2).
Corridor: `--episodes` seeded corridor crowds (the tree's layout.corridor draws the starts and
the desired speeds, env.social_force with the corridor's walls moves them, the crowd alone: no
robot) over env.timeout_steps; a pedestrian counts as present while inside the walls' x range
and not yet within stop_radius of its goal (arrived pedestrians stand still).

Reported: the two-sample Kolmogorov-Smirnov statistic (largest CDF gap) of the minimum distances
and of the speeds, quantiles, and "objective" = max(KS all encounters, KS head-on encounters,
KS walking speed) (OBJECTIVE; "objective_distance": the first two only, the calibration's
target before the speeds were matched).

`--search`: the calibration over the crowd's Social Force strength A, range B and anisotropy
lambda (GRID, env.social_force.*) and its desired speed (SPEED_GRID: layout.corridor.speed_mean
/ speed_std, the corridor generator's N(mean, std) m/s, clipped): every point of the product,
and the calibrated preset (configs/crowd_calibrated.toml over the tree: SocialForceConfig.
calibrated() at the tree's speeds while the file sets none), `--search-episodes` crowds each
(the same seeded starts and speed draws).
Every point is a set of `--set` assignments ("settings"), applied to the tree as `shine bench
--set` would; up to `--search-chunk` points run as one batched rollout (the GRID fields traced,
one compile). The best (lowest objective) point is written as DIR/crowd_best.toml
(`shine bench --config DIR/crowd_best.toml`, or this script's `--config`).
`--robot-outcomes K` (with --search; 0: none): `shine bench` in the corridor (the shipped
configuration, the tree's --config / --set, then the point's settings) for the K best distinct
points and the preset, `--robot-planners` at `--robot-episodes` episodes of the same seed
(paired: the same starts and desired-speed draws), `--robot-parallel` runs at a time (on a GPU
they share the card); each run's files under DIR/robot/NAME/, and per point and planner the
success and collision rates with Wilson intervals and the time to goal (benchmarks.worlds'
summary) under "robot_outcomes". Writes DIR/crowd_realism.json (with "config") and
DIR/crowd_realism.png (CDFs of both quantities).
"""

from __future__ import annotations

import argparse
import functools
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
#: The desired-speed grid (--search): the corridor generator's mean and std, m/s.
SPEED_GRID = {"speed_mean": (0.9, 1.0, 1.1, 1.2, 1.4), "speed_std": (0.15, 0.26)}
#: The config-tree section of each searched field (a point's `--set` keys).
SECTIONS = {**{k: "env.social_force" for k in GRID}, **{k: "layout.corridor" for k in SPEED_GRID}}
OBJECTIVE = "max(KS all encounters, KS head-on encounters, KS walking speed)"
BEST_FILE = "crowd_best.toml"
#: The calibrated preset (SocialForceConfig.calibrated()'s values), the search's "preset" row.
PRESET_FILE = Path(__file__).resolve().parent.parent / "configs" / "crowd_calibrated.toml"
ROBOT_PLANNERS = "shine,gmpcc,lmpcc"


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


def batch_encounters(positions: np.ndarray, present: np.ndarray, *, radius: float = 3.0,
                     min_speed: float = 0.3, dt: float = 0.4) -> dict:
    """`encounters` of E crowds at once, pooled: positions (E, T, P, 2) m, present (E, T, P).

    The same pairs and values, episode by episode in order, as concatenating `encounters` of
    each episode; vectorised over episodes and pairs (one loop over the T frames), for the small
    corridor crowds (the recordings' hundreds of tracks use `encounters`, which indexes the
    present ones per frame)."""
    pos = positions.astype(np.float64)
    e_len, t_len, n = present.shape
    best = np.full((e_len, n, n), np.inf)
    first = np.full((e_len, n, n), -1)
    last = np.full((e_len, n, n), -1)
    for t in range(t_len):
        both = present[:, t, :, None] & present[:, t, None, :]
        d = np.linalg.norm(pos[:, t, :, None] - pos[:, t, None], axis=-1)
        best = np.where(both, np.minimum(best, d), best)
        first = np.where(both & (first < 0), t, first)
        last = np.where(both, t, last)
    i, j = np.triu_indices(n, 1)
    e, k = np.nonzero(best[:, i, j] < radius)
    i, j = i[k], j[k]
    t0, t1 = first[e, i, j], last[e, i, j]
    di, dj = pos[e, t1, i] - pos[e, t0, i], pos[e, t1, j] - pos[e, t0, j]
    ni, nj = np.linalg.norm(di, axis=-1), np.linalg.norm(dj, axis=-1)
    span = np.maximum(t1 - t0, 1) * dt
    moving = (t1 > t0) & (ni / span >= min_speed) & (nj / span >= min_speed)
    cos = np.sum(di * dj, -1) / np.maximum(ni * nj, 1e-12)
    return {"distance": best[e, i, j], "cos": cos, "moving": moving}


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

    positions (..., T, P, 2) m, present (..., T, P) bool (leading axes: episodes, pooled in
    order), dt s between frames.
    """
    both = present[..., 1:, :] & present[..., :-1, :]
    pos = positions.astype(np.float64)
    step = np.linalg.norm(pos[..., 1:, :, :] - pos[..., :-1, :, :], axis=-1)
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


@functools.cache
def _crowd_rollout(config, steps: int):
    """jit(vmap over points of vmap over episodes) of the crowd alone, 2.5 Hz positions
    (N, E, T//STRIDE + 1, P, 2): config's GRID fields (strength, range, anisotropy_lambda) are
    traced, given per point as params (N, 3), so a grid compiles once per batch shape."""
    import dataclasses

    import jax

    from shine_sim import social_force as sf

    def one(params, crowd):
        cfg = dataclasses.replace(config, **dict(zip(GRID, params, strict=True)))
        run = lambda s: sf.rollout(s, None, None, config=cfg, n_steps=steps)[1][::STRIDE]
        return jax.vmap(run)(crowd)

    return jax.jit(jax.vmap(one))


def _static_part(config):
    """config with its GRID fields zeroed: points with equal static parts share a rollout."""
    import dataclasses

    return dataclasses.replace(config, **dict.fromkeys(GRID, 0.0))


def corridor_tracks(sf_configs, layouts, *, episodes: int, seed: int, n_peds: int, steps: int):
    """Corridor crowds without a robot, one batch of E = episodes per point i (sf_configs[i]
    moves layouts[i]'s crowds; None: the reference layout), all in one batched rollout:
    positions (N, E, T//STRIDE + 1, P, 2) m at 2.5 Hz, present (same without the last axis) bool
    and goals (N, E, P, 2) m. Each layout's crowds are `shine bench`'s corridor episodes of that
    layout and seed (shine_sim.env.make_scenarios); the configs may differ in GRID's fields only
    (ValueError otherwise)."""
    import jax
    import jax.numpy as jnp

    from shine_sim import env

    if len(sf_configs) != len(layouts) or not sf_configs:
        raise ValueError(f"one layout per Social Force config, got {len(sf_configs)} and "
                         f"{len(layouts)}")
    made = {}
    for layout in layouts:
        if layout not in made:
            made[layout] = env.make_scenarios("corridor", seed, episodes, n_peds, layout=layout)
    static = {_static_part(c) for c in sf_configs}
    if len(static) > 1:
        raise ValueError(f"the Social Force configs of one batch may differ in "
                         f"{', '.join(GRID)} only")
    first = made[layouts[0]]
    config = first.social_force_config(_static_part(sf_configs[0]))
    if any(tuple(made[lay].walls) != tuple(first.walls) for lay in made):
        raise ValueError("the layouts of one batch must share their walls")
    crowd = jax.tree.map(lambda *xs: jnp.stack(xs), *[made[lay].crowd for lay in layouts])
    params = jnp.asarray([[getattr(c, k) for k in GRID] for c in sf_configs], jnp.float32)
    traj = np.asarray(_crowd_rollout(config, steps)(params, crowd))
    goals = np.asarray(crowd.goals)
    x0, x1 = min(w[0] for w in config.walls), max(w[2] for w in config.walls)
    inside = (traj[..., 0] >= x0) & (traj[..., 0] <= x1)
    arrived = np.linalg.norm(traj - goals[:, :, None], axis=-1) < config.stop_radius
    return traj, inside & ~arrived, goals


def corridor_samples(sf_configs, layouts, *, episodes: int, seed: int, n_peds: int, steps: int,
                     radius: float = 3.0) -> list[dict]:
    """[{"encounters", "speeds"}] of the corridor crowd per point (sf_configs[i], layouts[i]);
    see the module doc and `corridor_tracks`."""
    traj, present, _ = corridor_tracks(sf_configs, layouts, episodes=episodes, seed=seed,
                                       n_peds=n_peds, steps=steps)
    dt = STRIDE * sf_configs[0].dt
    return [{"encounters": batch_encounters(traj[i], present[i], radius=radius, dt=dt),
             "speeds": walking_speeds(traj[i], present[i], dt)} for i in range(len(traj))]


def objective(ks_all: float, ks_head_on: float, ks_walking_speed: float) -> float:
    """The calibration's target (OBJECTIVE): the largest of the three KS statistics."""
    return max(ks_all, ks_head_on, ks_walking_speed)


def compare(ours: dict, data: dict) -> dict:
    """KS statistics of ours against data: minimum distances per geometry (GEOMETRIES with
    encounters on both sides), speeds (all samples and moving ones); the summaries of ours;
    "objective": `objective` of the "all" and "head-on" distance statistics and the walking
    speeds' (OBJECTIVE, the calibration's target); "objective_distance": the larger of the two
    distance statistics alone."""
    g_ours, g_data = geometry_masks(ours["encounters"]), geometry_masks(data["encounters"])
    d_ours, d_data = ours["encounters"]["distance"], data["encounters"]["distance"]
    ks = {g: ks_statistic(d_ours[m], d_data[g_data[g]]) for g, m in g_ours.items()
          if m.sum() and g_data[g].sum()}
    walking = lambda v: v[v >= MOVING_SPEED]
    ks_walking = ks_statistic(walking(ours["speeds"]), walking(data["speeds"]))
    head_on = ks.get("head-on", 1.0)  # no head-on encounter at all: the worst match
    return {"ks_distance": ks, "objective": objective(ks["all"], head_on, ks_walking),
            "objective_distance": max(ks["all"], head_on),
            "ks_speed": ks_statistic(ours["speeds"], data["speeds"]),
            "ks_walking_speed": ks_walking,
            "distances": {g: summary(d_ours[m]) for g, m in g_ours.items() if m.sum()},
            "speeds": summary(ours["speeds"]),
            "walking_speeds": summary(walking(ours["speeds"]))}


def data_summary(data: dict) -> dict:
    g = geometry_masks(data["encounters"])
    d = data["encounters"]["distance"]
    return {"distances": {k: summary(d[m]) for k, m in g.items() if m.sum()},
            "speeds": summary(data["speeds"]),
            "walking_speeds": summary(data["speeds"][data["speeds"] >= MOVING_SPEED])}


def settings(point: dict) -> list[str]:
    """A point {field: value} (fields of GRID / SPEED_GRID) as `--set` assignments."""
    unknown = sorted(set(point) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown search field(s) {', '.join(unknown)}; use {', '.join(SECTIONS)}")
    return [f"{SECTIONS[k]}.{k}={v}" for k, v in point.items()]


def point_tree(tree, point: dict):
    """The tree with a point's settings applied through the `--set` path (shine_cli.config)."""
    from shine_cli.config import resolve_tree

    return resolve_tree(tree, assignments=settings(point))


def point_of(tree) -> dict:
    """The searched fields' values in a tree: {field: value}."""
    return {k: float(getattr(tree.env.social_force if SECTIONS[k] == "env.social_force"
                             else tree.layout.corridor, k)) for k in SECTIONS}


def preset_tree(tree):
    """The tree with the calibrated preset's file (PRESET_FILE: its env.social_force and, where
    it sets them, layout.corridor's speeds) applied over it."""
    from shine_cli.config import resolve_tree

    return resolve_tree(tree, files=[PRESET_FILE])


def best_toml(point: dict, row: dict) -> str:
    """The text of DIR/crowd_best.toml: the point as a partial tree for `--config`."""
    lines = ["# The best point of `python -m benchmarks.crowd_realism --search`: objective "
             f"{row['objective']:.4f} = {OBJECTIVE}",
             f"# (KS all {row['ks_distance']['all']:.4f}, head-on "
             f"{row['ks_distance'].get('head-on', float('nan')):.4f}, walking speed "
             f"{row['ks_walking_speed']:.4f}).",
             f"#   shine bench --config {BEST_FILE}"]
    for section in dict.fromkeys(SECTIONS.values()):
        lines += ["", f"[{section}]"]
        lines += [f"{k} = {float(v)!r}" for k, v in point.items() if SECTIONS[k] == section]
    return "\n".join(lines) + "\n"


def _row(point: dict, stage: str, r: dict) -> dict:
    return {"stage": stage, **point, "settings": settings(point), "objective": r["objective"],
            "objective_distance": r["objective_distance"], "ks_distance": r["ks_distance"],
            "ks_walking_speed": r["ks_walking_speed"],
            "median_walking_speed": r["walking_speeds"]["quantiles"]["0.5"],
            "median_head_on": (r["distances"].get("head-on") or {}).get("quantiles",
                                                                         {}).get("0.5")}


def evaluate(tree, points: list[dict], data: dict, *, stage, episodes: int, radius: float,
             chunk: int = 50) -> list[dict]:
    """Rows (`_row`) of points (each every SECTIONS field) over the tree: up to `chunk` points
    that differ in GRID's fields and speeds only run as one batched rollout (one compile per
    batch shape)."""
    groups: dict = {}
    for n, point in enumerate(points):
        t = point_tree(tree, point)
        groups.setdefault(_static_part(t.env.social_force), []).append((n, point, t))
    rows: dict[int, dict] = {}
    for items in groups.values():
        for lo in range(0, len(items), chunk):
            part = items[lo:lo + chunk]
            samples = corridor_samples([t.env.social_force for _, _, t in part],
                                       [t.layout for _, _, t in part], episodes=episodes,
                                       seed=tree.seed, n_peds=tree.pedestrians,
                                       steps=tree.env.timeout_steps, radius=radius)
            for (n, point, _), sample in zip(part, samples, strict=True):
                row = rows[n] = _row(point, stage, compare(sample, data))
                ks = row["ks_distance"]
                print(f"  [{stage}] {' '.join(row['settings'])}: objective "
                      f"{row['objective']:.3f} (all {ks['all']:.3f}, head-on "
                      f"{ks.get('head-on', float('nan')):.3f}, walking speed "
                      f"{row['ks_walking_speed']:.3f}; median {row['median_walking_speed']:.2f}"
                      " m/s)", flush=True)
    return [rows[n] for n in range(len(points))]


def grid_points(grid=GRID, speed_grid=SPEED_GRID) -> list[dict]:
    """Every point of the product of grid and speed_grid, as {field: value}."""
    both = {**grid, **speed_grid}
    return [dict(zip(both, values, strict=True))
            for values in itertools.product(*both.values())]


def search(tree, data: dict, *, episodes: int, radius: float, grid=GRID,
           speed_grid=SPEED_GRID, chunk: int = 50) -> dict:
    """The calibration (module doc): every point of grid x speed_grid and the calibrated preset
    (`preset_tree`), `episodes` crowds each; {"rows": best (lowest objective) first, each with
    "stage" "grid" or "preset"; "best": the first row; "preset": the preset's row}."""
    preset = point_of(preset_tree(tree))
    points = grid_points(grid, speed_grid)
    stage = ["grid"] * len(points)
    if preset not in points:
        points, stage = [*points, preset], [*stage, "preset"]
    rows = evaluate(tree, points, data, stage="grid", episodes=episodes, radius=radius,
                    chunk=chunk)
    for row, s in zip(rows, stage, strict=True):
        row["stage"] = s
    order = sorted(range(len(rows)), key=lambda i: rows[i]["objective"])
    return {"rows": [rows[i] for i in order], "best": rows[order[0]],
            "preset": rows[points.index(preset)]}


def point_name(point: dict) -> str:
    """A folder name of a point: A6_B0.75_l0.7_v1.0_s0.26."""
    short = {"strength": "A", "range": "B", "anisotropy_lambda": "l", "speed_mean": "v",
             "speed_std": "s"}
    return "_".join(f"{short[k]}{point[k]:g}" for k in SECTIONS)


def robot_outcomes(points: dict[str, dict], out: Path, *, episodes: int, planners: str,
                   seed: int, config_files=(), assignments=(), parallel: int = 1,
                   chunk: int | None = None) -> dict:
    """`shine bench` in the corridor per named point (benchmarks.worlds' command line: the
    shipped configuration, then config_files and assignments, then the point's settings), at
    most `parallel` at a time (XLA's preallocation off: they share a GPU), each into out/NAME/;
    returns {"points": {name: {"point", "command", "rc", "wall_s", "planners": {planner:
    figures}, "paired"}}} (figures: benchmarks.worlds.summarize's, with Wilson intervals)."""
    from benchmarks import worlds

    out.mkdir(parents=True, exist_ok=True)
    extra = [x for f in config_files for x in ("--config", str(f))]
    commands = {name: worlds.bench_command("corridor", episodes=episodes, planners=planners,
                                           out=out, chunk=chunk,
                                           settings=[*assignments, *settings(point)], seed=seed)
                for name, point in points.items()}
    for name, cmd in commands.items():  # worlds.bench_command writes into out/corridor
        cmd[cmd.index("--out") + 1] = str(out / name)
        cmd += extra
    status = worlds.run_parallel(commands, out, parallel=parallel, prog="robot outcomes")
    table = worlds.summarize(out, list(points))
    return {"episodes": episodes, "planners": planners.split(","), "seed": seed,
            "points": {name: {"point": points[name], "settings": settings(points[name]),
                              "command": " ".join(["shine", *commands[name][3:]]),
                              **status[name], "planners": table["worlds"][name],
                              "paired": table["paired"].get(name),
                              "device": (table["runs"].get(name) or {}).get("device")}
                       for name in points}}


def top_points(rows: list[dict], k: int) -> list[dict]:
    """The k best distinct points of the search's rows (best first), as {field: value}."""
    return [{f: r[f] for f in SECTIONS} for r in rows[:k]]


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
    parser.add_argument("--search-chunk", type=int, default=50, metavar="N",
                        help="grid points per batched rollout of --search (50)")
    parser.add_argument("--robot-outcomes", type=int, default=3, metavar="K",
                        help="with --search: `shine bench` for the K best points and the "
                        "preset (3; 0: none)")
    parser.add_argument("--robot-episodes", type=int, default=256,
                        help="episodes per point and planner of --robot-outcomes (256)")
    parser.add_argument("--robot-planners", default=ROBOT_PLANNERS,
                        help=f"planners of --robot-outcomes ({ROBOT_PLANNERS})")
    parser.add_argument("--robot-parallel", type=int, default=None, metavar="N",
                        help="`shine bench` runs at a time (default: all K + 1)")
    parser.add_argument("--data-dir", default=None, help="ETH/UCY directory ($SHINE_DATA)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    if min(args.episodes, args.search_episodes, args.robot_episodes, args.search_chunk) < 1 or \
            args.robot_outcomes < 0 or (args.robot_parallel is not None and
                                        args.robot_parallel < 1):
        parser.error("--episodes, --search-episodes, --search-chunk, --robot-episodes and "
                     "--robot-parallel must be >= 1, --robot-outcomes >= 0")
    from shine_sim.evaluation.bench import PLANNERS

    bad = [n for n in args.robot_planners.split(",") if n not in PLANNERS]
    if bad or not args.robot_planners:
        parser.error(f"unknown planner(s) {','.join(bad) or '(none)'}; use {','.join(PLANNERS)}")
    tree = resolve(args, values={"seed": args.seed})
    from shine_sim import social_force as sf
    from shine_sim.scenarios import LayoutConfig

    start = time.perf_counter()
    data = eth_ucy_samples(args.data_dir, radius=args.radius)
    run = dict(seed=tree.seed, n_peds=tree.pedestrians, steps=tree.env.timeout_steps,
               radius=args.radius)
    crowds = {"this tree's crowd": corridor_samples([tree.env.social_force], [tree.layout],
                                                    episodes=args.episodes, **run)[0]}
    preset = preset_tree(tree)
    for name, cfg, layout in (
            ("reference crowd", sf.SocialForceConfig(dt=tree.env.control_dt), LayoutConfig()),
            ("calibrated preset", preset.env.social_force, preset.layout)):
        if (tree.env.social_force, tree.layout) != (cfg, layout):
            crowds[name] = corridor_samples([cfg], [layout], episodes=args.episodes, **run)[0]
    report = {
        "config": config_dict(tree), "episodes": args.episodes, "radius": args.radius,
        "stride": STRIDE, "moving_speed": MOVING_SPEED, "objective": OBJECTIVE,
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
        t0 = time.perf_counter()
        found = search(tree, data, episodes=args.search_episodes, radius=args.radius,
                       chunk=args.search_chunk)
        best = found["best"]
        point = {k: best[k] for k in SECTIONS}
        report["search"] = {
            "grid": {k: list(v) for k, v in GRID.items()},
            "speed_grid": {k: list(v) for k, v in SPEED_GRID.items()},
            "episodes": args.search_episodes, "objective": OBJECTIVE,
            "points": len(found["rows"]),
            "rows": found["rows"], "best": {**best, "config_file": BEST_FILE},
            "preset": found["preset"],
            "preset_is_best": all(best[k] == found["preset"][k] for k in SECTIONS),
            "eth_ucy_median_walking_speed":
                report["eth_ucy"]["walking_speeds"]["quantiles"]["0.5"],
            "wall_s": round(time.perf_counter() - t0, 1)}
        from shine_jax.atomic import write_text

        args.out.mkdir(parents=True, exist_ok=True)
        write_text(args.out / BEST_FILE, best_toml(point, best))
        print(f"best: {' '.join(best['settings'])}: objective {best['objective']:.3f} (the "
              f"preset's {found['preset']['objective']:.3f}); wrote {args.out / BEST_FILE}")
        write_report(args.out, "crowd_realism.json", report)  # keep the search if bench fails
        if args.robot_outcomes:
            points = {f"top{i + 1}_{point_name(p)}": p
                      for i, p in enumerate(top_points(found["rows"], args.robot_outcomes))}
            preset = {k: found["preset"][k] for k in SECTIONS}
            if preset not in points.values():
                points[f"preset_{point_name(preset)}"] = preset
            t0 = time.perf_counter()
            report["robot_outcomes"] = robot_outcomes(
                points, args.out / "robot", episodes=args.robot_episodes,
                planners=args.robot_planners, seed=tree.seed, config_files=args.config_files,
                assignments=args.set, parallel=args.robot_parallel or len(points))
            report["robot_outcomes"]["wall_s"] = round(time.perf_counter() - t0, 1)
    report["wall_s"] = time.perf_counter() - start
    write_report(args.out, "crowd_realism.json", report)
    plot(args.out / "crowd_realism.png", data, crowds, args.radius)


if __name__ == "__main__":
    main()
