"""Class coverage of the guidance planner: does it find the homology classes that matter?

    python -m benchmarks.class_coverage --out DIR [--families crossing head_on ...] [--scenes 64]
        [--keys 4] [--oracle-keys 16] [--oracle-samples 2048] [--seed 0] [--quick]
        [--set planner.guidance.FIELD=VALUE ...] [--oracle-cache DIR]

Definitions (per scene; metres, steps of the family's GuidanceConfig):

- class ("own" label): the H vector of a returned path, `GuidanceResult.h[k]` (M,) rounded to
  integers (masked obstacles are 0), for the valid slots `GuidanceResult.valid[k]`. H is relative
  to the straight line from the start to the path's own end (its goal), as in the planner's own
  deduplication.
- common class ("common" label): `homology.relative_h(path, line, obstacles) * mask` of the same
  valid paths, rounded, with `line` ONE straight constant-velocity line per scene from the start
  to the goal of least |goal - start| + goal cost (ties: the first), sampled at steps 0..N;
  relative_h closes the loop at t = T with the segment between the two ends, so paths to
  different goals are comparable. Two paths share a common label iff they pass every pedestrian
  the same way relative to that one line. Why both: with several goals (the corridor's grid of
  15) the own label of a path depends on its goal, since the straight lines to two goals can pass
  a pedestrian on different sides: two paths that pass every pedestrian on the same physical
  sides but end at different goals can get different own labels. Own labels are what the planner
  deduplicates by (so n_valid counts them); common labels count physically distinct ways past
  the crowd, so part of the own-label oracle classes "missed" are goal variants of a class the
  planner did return. With one goal the two labellings are the same (line = every path's own
  reference line). Computed inside the jitted plan function, next to `h`.
- cost of a path: J_len + goal cost = `length[k] + goal_cost[k]` (m plus the goal's cost, m for
  every family here): the returned, smoothed path's polyline length plus its goal's cost. The
  planner ranks its candidates by the same sum, on the piecewise-linear path before smoothing.
- oracle: the union of the distinct classes returned over `--oracle-keys` keys by two planners
  at a large budget (`--oracle-samples` samples, n_paths 16 and a larger roadmap and beam:
  ORACLE_SIZE): the family's default GuidanceConfig and the same with seed_pedestrians=0 (the
  pure random Visibility-PRM; skipped where GuidanceConfig has no such field or it is already 0).
  Each class keeps its cheapest member's cost over all those plans. Both unions are kept, one
  per labelling; under common labels the goal variants of a physical class merge into one class
  with the least cost of its members. The oracle does not depend on the evaluated config, so runs
  with different `--set planner.guidance.*` share one (cached on disk: npz files keyed by
  family, scene count, seed, oracle budget and a digest of ORACLE_FORMAT, the scenes and the
  oracle configs).
- evaluated planner: the family's default GuidanceConfig with the tree's `planner.guidance.*`
  settings, planned with `--keys` keys per scene. K = its n_paths (4 by default).
- recall@K of one plan: |returned classes among the oracle's K' cheapest| / K', K' = min(K, number
  of oracle classes). Oracle classes tied with the K'-th cheapest (within 1e-6) all count as
  "cheapest", and the hits are capped at K'. Scenes whose oracle is empty (no valid path at the
  oracle's budget) have no recall and are left out of it (`scenes_with_oracle`).
- classes returned: distinct labels among the valid paths (`n_valid` under own labels; can be
  fewer under common labels); shares of plans with more than one class and with >= 3 classes.
- returned outside the oracle: share of returned classes the oracle does not have (a check on
  the oracle's budget; 0 when the oracle is complete).
- Every figure is computed for both labellings: the JSON row's keys without a suffix are the own
  labels, the same names with `_common` (intervals `..._common_ci`) the common labels, e.g.
  `recall_at_k` / `recall_at_k_common`, `oracle_classes_mean_common`,
  `mean_classes_returned_common`; the table shows both recalls.
- ms per plan batched: wall time of the evaluated plans, jit(vmap(plan)) over chunks of
  `--chunk` plans after compilation, divided by the number of plans, on the default device.

Each value is the mean over scenes and keys; [95 %] intervals are percentile bootstraps over
scenes (2000 resamples of per-scene means: keys of one scene are not independent).

Families (scenes are seeded by `--seed` and the family name):
- crossing: two pedestrians cross the 5 m route in opposite directions (benchmarks.guidance's
  `crossing` with jitter: positions +-0.3 m, speeds +-20 %); GuidanceConfig().
- head_on: one or two pedestrians walk toward the robot along its 6 m route (lateral offset
  +-0.5 m); GuidanceConfig().
- corridor: 12-pedestrian snapshots of closed-loop Guidance-MPCC corridor episodes (shine_sim.env,
  `--corridor-episodes`, one snapshot every `--snapshot-every` s from a random offset), turned
  into guidance inputs as Planner._step does (goal grid, constant-velocity prediction, radius
  PlannerConfig.planning_radius); PlannerConfig().guidance. Snapshots are cached.
- crowd24, crowd48: random crowds of 24 / 48 pedestrians (benchmarks.guidance's `scene`).
- eth_ucy: ETH/UCY planning problems (shine_train.problems, the five test scenes in turn) with
  GuidanceConfig.training(); the data directory is `--data-dir`, else $SHINE_DATA, else the cache.

Writes DIR/class_coverage.json (strict JSON) and DIR/class_coverage.md and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import hashlib
import io
import json
import math
import os
import platform
import sys
import time
import zlib
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report

PROG = "python -m benchmarks.class_coverage"
FAMILIES = ("crossing", "head_on", "corridor", "crowd24", "crowd48", "eth_ucy")
#: plan's array arguments, in order; a family's scenes are a dict of these, stacked (S, ...).
ARGS = ("start", "start_velocity", "goals", "goal_costs", "obstacles", "obstacle_radii",
        "obstacle_mask")
#: Size overrides of the oracle planners (besides n_samples = --oracle-samples).
ORACLE_SIZE = {"n_paths": 16, "beam_width": 32, "max_connectors": 64, "max_guards": 12,
               "max_hops": 4}
#: Default sizes, and those of --quick (explicit flags win over both).
SIZES = {"scenes": 64, "keys": 4, "oracle_keys": 16, "oracle_samples": 2048,
         "corridor_episodes": 8}
QUICK = {"scenes": 4, "keys": 2, "oracle_keys": 2, "oracle_samples": 256, "corridor_episodes": 2}
COST_TIE = 1e-6  # cost difference counted as a tie at the K-th cheapest class
#: Version of the cached oracle files (part of their digest): 2 added the common-label union.
ORACLE_FORMAT = 2
#: Suffix of the common-label figures in a JSON row (and of the arrays in an oracle file).
COMMON = "_common"
N_BOOT = 2000


# --- classes, oracle and recall (pure, numpy) ----------------------------------------------------


def class_keys(h: np.ndarray, valid: np.ndarray) -> list[tuple[int, ...]]:
    """Distinct classes of one plan in slot order: h (K, M) H vectors, rounded to integers,
    for valid (K,) bool slots. Returns a list of hashable tuples of M ints."""
    rounded = np.rint(np.asarray(h, np.float64)).astype(np.int64)
    out: dict[tuple[int, ...], None] = {}
    for row, ok in zip(rounded, np.asarray(valid, bool), strict=True):
        if ok:
            out.setdefault(tuple(int(x) for x in row), None)
    return list(out)


def common_line(start, goals, goal_costs, steps: int):
    """The scene's common reference line: the straight constant-velocity line (steps+1, 2) from
    start (2,) to the goal of least |goal - start| + goal cost (goals (G, 2), goal_costs (G,);
    ties: the first; non-finite scores never win), sampled at steps 0..steps. jax, jittable."""
    import jax.numpy as jnp

    start, goals = jnp.asarray(start), jnp.asarray(goals)
    d = goals - start
    score = jnp.sqrt(jnp.sum(d * d, -1)) + jnp.asarray(goal_costs, goals.dtype)
    score = jnp.where(jnp.isfinite(score), score, jnp.inf)
    goal = goals[jnp.argmin(score)]
    frac = jnp.linspace(0.0, 1.0, steps + 1, dtype=goals.dtype)[:, None]
    return start + frac * (goal - start)


def common_h(paths, valid, line, obstacles, mask):
    """Common labels of one plan: homology.relative_h of each path (K, N+1, 2) relative to the
    scene's common line (N+1, 2) (common_line), times mask (M,) bool, 0 for invalid (K,) slots
    (as GuidanceResult.h). obstacles (M, N+1, 2). Returns (K, M) integers as floats. jax."""
    import jax.numpy as jnp

    from shine_jax import homology

    h = homology.relative_h(paths, line, obstacles) * jnp.asarray(mask, paths.dtype)
    return jnp.where(jnp.asarray(valid, bool)[:, None], h, 0.0)


def scene_classes(h: np.ndarray, valid: np.ndarray, keys: int) -> list[list[list]]:
    """class_keys of plans (P, K, M) / (P, K) ordered scene-major (P = scenes x keys), grouped
    as found[scene][key]."""
    return [[class_keys(h[i * keys + j], valid[i * keys + j]) for j in range(keys)]
            for i in range(len(h) // keys)]


def oracle_union(*results, into: dict | None = None) -> dict[tuple[int, ...], float]:
    """Union of the classes of several plans of one scene, each with its cheapest member's cost.

    results: (h (K, M), valid (K,), cost (K,)) per plan, cost = J_len + goal cost (m);
    into: a {class: cost} dict to update in place (else a new one). Returns {class: min cost}.
    """
    out = {} if into is None else into
    for h, valid, cost in results:
        rounded = np.rint(np.asarray(h, np.float64)).astype(np.int64)
        for row, ok, c in zip(rounded, np.asarray(valid, bool), np.asarray(cost, np.float64),
                              strict=True):
            if ok:
                key = tuple(int(x) for x in row)
                out[key] = min(float(c), out.get(key, math.inf))
    return out


def cheapest_classes(oracle_classes: Sequence, oracle_costs: Sequence[float], k: int,
                     tol: float = COST_TIE) -> set:
    """The oracle's min(k, n) cheapest classes, plus any tied (within tol) with the last of them."""
    n = len(oracle_classes)
    if n == 0 or k <= 0:
        return set()
    costs = np.asarray(oracle_costs, np.float64)
    kth = np.sort(costs)[min(k, n) - 1]
    return {c for c, v in zip(oracle_classes, costs, strict=True) if v <= kth + tol}


def recall_of_cheapest(oracle_classes: Sequence, oracle_costs: Sequence[float],
                       found_classes: Iterable, k: int, tol: float = COST_TIE) -> float:
    """Recall of the oracle's k cheapest classes among found_classes (hashable class keys).

    K' = min(k, number of oracle classes); classes tied with the K'-th cheapest count as cheapest
    and the hits are capped at K'. Returns hits / K' in [0, 1]; NaN when the oracle is empty.
    """
    n = len(oracle_classes)
    if n == 0:
        return math.nan
    kk = min(k, n)
    top = cheapest_classes(oracle_classes, oracle_costs, kk, tol)
    hits = len(top & set(found_classes))
    return min(hits, kk) / kk


def plan_metrics(found: Sequence, oracle: dict, k: int) -> dict[str, float]:
    """Metrics of one plan's classes found (distinct, as from class_keys) against an oracle
    {class: cost}: recall (NaN for an empty oracle), n (classes), outside (of them not in the
    oracle)."""
    classes = list(oracle)
    return {"recall": recall_of_cheapest(classes, [oracle[c] for c in classes], found, k),
            "n": float(len(found)), "outside": float(sum(c not in oracle for c in found))}


def bootstrap_interval(per_scene: np.ndarray, seed: int = 0, n_boot: int = N_BOOT,
                       level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of per-scene values (S,) (NaN entries dropped);
    (NaN, NaN) when none is left."""
    x = np.asarray(per_scene, np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return math.nan, math.nan
    if len(x) == 1 or np.all(x == x[0]):
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n_boot, len(x)))].mean(1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


# --- the evaluated planner's guidance (the tree's planner.guidance.*) ---------------------------


#: PlannerConfig fields the scenes and the oracle are built for (their horizon and step).
FIXED_FIELDS = ("horizon_steps", "dt")
#: PlannerConfig fields that reach the guidance (PlannerConfig.OWNED) and may be changed here.
PLANNER_FIELDS = {"v_max": "max_velocity", "a_max": "max_acceleration",
                  "robot_radius": "robot_radius"}


def guidance_overrides(planner) -> dict:
    """{GuidanceConfig field: value} the tree's planner asks for beyond the defaults
    (`--set planner.guidance.X=...`, and planner.v_max / a_max / robot_radius, which the
    planner fills into its guidance); the evaluated planner of every family is its default
    GuidanceConfig with these. Raises ValueError (one line) for the horizon or step, which the
    scenes and the oracle fix."""
    from shine_jax import guidance
    from shine_jax.planner import PlannerConfig

    default = PlannerConfig()
    for name in FIXED_FIELDS:
        if getattr(planner, name) != getattr(default, name):
            raise ValueError(f"planner.{name} is fixed by the scenes and the oracle")
    filled = {t.split(".", 1)[1] for targets in PlannerConfig.OWNED.values() for t in targets
              if t.startswith("guidance.")}
    out = {f.name: getattr(planner.guidance, f.name)
           for f in dataclasses.fields(guidance.GuidanceConfig)
           if f.name not in filled
           and getattr(planner.guidance, f.name) != getattr(default.guidance, f.name)}
    out.update({field: getattr(planner, name) for name, field in PLANNER_FIELDS.items()
                if getattr(planner, name) != getattr(default, name)})
    return out


def apply_overrides(config, overrides: dict):
    """dataclasses.replace(config, **overrides); the config's own checks raise ValueError."""
    try:
        return dataclasses.replace(config, **overrides)
    except (TypeError, ValueError) as e:
        raise ValueError(f"planner.guidance: {e}") from None


def oracle_configs(base, samples: int) -> dict:
    """{name: config} of the oracle planners for a family's base GuidanceConfig: "default" and,
    where GuidanceConfig has seed_pedestrians and it is not 0, "seed_pedestrians=0"."""
    big = dataclasses.replace(base, n_samples=samples, **ORACLE_SIZE)
    out = {"default": big}
    names = {f.name for f in dataclasses.fields(base)}
    if "seed_pedestrians" in names and base.seed_pedestrians != 0:
        out["seed_pedestrians=0"] = dataclasses.replace(big, seed_pedestrians=0)
    return out


# --- scene families (numpy; dict of ARGS stacked over scenes) ------------------------------------


def _stack(scenes: list[tuple]) -> dict[str, np.ndarray]:
    arrays = [np.stack(x) for x in zip(*scenes, strict=True)]
    out = dict(zip(ARGS[:6], arrays[:6], strict=True))
    for name in ("start", "start_velocity", "goals", "goal_costs", "obstacles", "obstacle_radii"):
        out[name] = out[name].astype(np.float32)
    if len(arrays) == 7:
        out["obstacle_mask"] = arrays[6].astype(bool)
    else:
        out["obstacle_mask"] = np.ones(out["obstacle_radii"].shape, bool)
    return out


def crossing_scenes(rng: np.random.Generator, n: int, config) -> dict[str, np.ndarray]:
    """n jittered crossings: start (0, 0), v0 (1, 0) m/s, goal (5, 0); pedestrian 1 at x = 1.7
    walking +y from y = -2.2, pedestrian 2 at x = 3.3 walking -y from y = 3.8, 1 m/s, radius
    0.3 m; every start coordinate +- U(0.3) m, every speed x U(0.8, 1.2)."""
    t = np.arange(config.horizon_steps + 1) * config.dt
    out = []
    for _ in range(n):
        j = rng.uniform(-0.3, 0.3, (2, 2))
        s = rng.uniform(0.8, 1.2, 2)
        p1 = np.stack([1.7 + j[0, 0] + 0 * t, -2.2 + j[0, 1] + s[0] * t], -1)
        p2 = np.stack([3.3 + j[1, 0] + 0 * t, 3.8 + j[1, 1] - s[1] * t], -1)
        out.append((np.zeros(2), np.array([1.0, 0.0]), np.array([[5.0, 0.0]]), np.zeros(1),
                    np.stack([p1, p2]), np.full(2, 0.3)))
    return _stack(out)


def head_on_scenes(rng: np.random.Generator, n: int, config) -> dict[str, np.ndarray]:
    """n head-on encounters: start (0, 0), v0 (1, 0) m/s, goal (6, 0); a pedestrian starting at
    x ~ U(4, 7) m and, in half the scenes, a second at x ~ U(7.5, 10) m (else masked), each at
    y ~ U(-0.5, 0.5) m walking -x at U(0.8, 1.4) m/s with a lateral drift N(0, 0.05) m/s;
    radius 0.3 m. M = 2."""
    t = np.arange(config.horizon_steps + 1) * config.dt
    out = []
    for _ in range(n):
        x0 = np.array([rng.uniform(4.0, 7.0), rng.uniform(7.5, 10.0)])
        y0 = rng.uniform(-0.5, 0.5, 2)
        v = np.stack([-rng.uniform(0.8, 1.4, 2), rng.normal(0.0, 0.05, 2)], -1)
        peds = np.stack([x0, y0], -1)[:, None] + v[:, None] * t[None, :, None]
        mask = np.array([True, rng.uniform() < 0.5])
        peds = np.where(mask[:, None, None], peds, 0.0)
        out.append((np.zeros(2), np.array([1.0, 0.0]), np.array([[6.0, 0.0]]), np.zeros(1),
                    peds, np.full(2, 0.3), mask))
    return _stack(out)


def crowd_scenes(rng: np.random.Generator, n: int, config, m: int) -> dict[str, np.ndarray]:
    """n random crowds of m pedestrians (benchmarks.guidance.scene: goal (6, 0), radius 0.3 m)."""
    from benchmarks.guidance import scene

    return _stack([scene(rng, m, config.horizon_steps, config.dt) for _ in range(n)])


def corridor_snapshots(seed: int, episodes: int, every_s: float, progress: bool = False
                       ) -> dict[str, np.ndarray]:
    """Snapshots of closed-loop Guidance-MPCC corridor episodes (shine_sim.env.run_batch, 12
    pedestrians, scenario seed `seed`), one every every_s s from a random offset per episode
    (numpy seed `seed`), before each episode's end. Returns robot_pose (Q, 3), robot_velocity
    (Q, 2) [v, omega], goal (Q, 2), pedestrian_positions, pedestrian_velocities (Q, P, 2) m, m/s,
    pedestrian_mask (Q, P), episode (Q,), step (Q,)."""
    import jax

    from shine_jax.planner import Planner, PlannerConfig
    from shine_sim.env import EnvConfig, make_scenarios, run_batch

    env = EnvConfig(early_exit=True)
    if progress:
        print(f"corridor: simulating {episodes} Guidance-MPCC episodes for snapshots", flush=True)
    planner = Planner(PlannerConfig(kind="gmpcc"))
    traj = jax.device_get(run_batch(planner, make_scenarios("corridor", seed, episodes, 12), env))
    stride = max(1, round(every_s / env.control_dt))
    rng = np.random.default_rng([seed, 7])
    rows = []
    for e in range(episodes):
        end = int(traj.end_step[e])
        rows += [(e, t) for t in range(int(rng.integers(0, stride)), end, stride)]
    e_idx = np.array([r[0] for r in rows], np.int64)
    t_idx = np.array([r[1] for r in rows], np.int64)
    return {"robot_pose": np.asarray(traj.robot_pose)[e_idx, t_idx],
            "robot_velocity": np.asarray(traj.robot_velocity)[e_idx, t_idx],
            "goal": np.asarray(traj.goal)[e_idx],
            "pedestrian_positions": np.asarray(traj.pedestrian_positions)[e_idx, t_idx],
            "pedestrian_velocities": np.asarray(traj.pedestrian_velocities)[e_idx, t_idx],
            "pedestrian_mask": np.asarray(traj.pedestrian_mask)[e_idx],
            "episode": e_idx, "step": t_idx}


def guidance_inputs(snapshots: dict[str, np.ndarray], planner_config) -> dict[str, np.ndarray]:
    """Guidance inputs of observation snapshots (leading axis Q), built as Planner._step does with
    prediction "observed": goals and goal costs from planner.goal_grid, constant-velocity
    predictions over the MPC horizon (masked and non-finite tracks zeroed and masked), radii
    PlannerConfig.planning_radius, start velocity v (cos psi, sin psi)."""
    import jax
    import jax.numpy as jnp

    from shine_jax import prediction
    from shine_jax.planner import goal_grid

    mcfg = planner_config.mpc

    def one(pose, velocity, goal, ped_pos, ped_vel, ped_mask):
        ped_ok = ped_mask & jnp.all(jnp.isfinite(ped_pos), -1)
        pos = jnp.where(ped_ok[:, None], ped_pos, 0.0)
        vel_ok = ped_ok & jnp.all(jnp.isfinite(ped_vel), -1)
        vel = jnp.where(vel_ok[:, None], ped_vel, 0.0)
        pred = prediction.constant_velocity(pos, vel, steps=mcfg.horizon_steps, dt=mcfg.dt)
        pred = jnp.where(ped_ok[:, None, None], pred, 0.0)
        goals, goal_costs = goal_grid(pose[:2], goal, planner_config)
        heading = jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
        radii = jnp.full(ped_ok.shape, planner_config.planning_radius, pred.dtype)
        return pose[:2], velocity[0] * heading, goals, goal_costs, pred, radii, ped_ok

    s = {k: jnp.asarray(v) for k, v in snapshots.items()}
    arrays = jax.vmap(one)(s["robot_pose"], s["robot_velocity"], s["goal"],
                           s["pedestrian_positions"], s["pedestrian_velocities"],
                           s["pedestrian_mask"])
    return _stack(list(zip(*[np.asarray(a) for a in arrays], strict=True)))


def corridor_scenes(rng: np.random.Generator, n: int, *, seed: int, episodes: int, every_s: float,
                    cache: Path, progress: bool = False) -> dict[str, np.ndarray]:
    """n corridor snapshots (all of them when fewer), picked with rng from the cached (else
    simulated) snapshots of corridor_snapshots, as guidance inputs (guidance_inputs)."""
    from shine_jax.planner import PlannerConfig

    path = cache / f"corridor_snapshots_e{episodes}_seed{seed}_every{every_s:g}.npz"
    if path.is_file():
        with np.load(path) as z:
            snaps = {k: z[k] for k in z.files}
    else:
        snaps = corridor_snapshots(seed, episodes, every_s, progress)
        _save_npz(path, snaps)
    q = len(snaps["episode"])
    pick = np.sort(rng.choice(q, min(n, q), replace=False))
    return guidance_inputs({k: v[pick] for k, v in snaps.items()}, PlannerConfig(kind="gmpcc"))


def eth_ucy_problems(rng: np.random.Generator, per_scene: int, data_dir: str | None = None):
    """Up to per_scene random full-window problems (shine_train.problems) of each test scene, built
    only for the picked windows (files with none picked are not built)."""
    from shine_train import eth_ucy
    from shine_train import problems as tp

    parts = []
    for scene in eth_ucy.SCENES:
        recs = [eth_ucy.load_recording(name, data_dir) for name in eth_ucy.SCENES[scene]]
        counts = [tp.count_problems(rec) for rec in recs]
        pick = np.sort(rng.choice(sum(counts), min(per_scene, sum(counts)), replace=False))
        offset = 0
        for rec, count in zip(recs, counts, strict=True):
            select = pick[(pick >= offset) & (pick < offset + count)] - offset
            offset += count
            if len(select):
                parts.append(tp.from_recording(rec, index=eth_ucy.FILES.index(rec.name),
                                               select=select))
    return tp.Problems.concatenate(parts)


def eth_ucy_scenes(rng: np.random.Generator, n: int, data_dir: str | None = None
                   ) -> dict[str, np.ndarray] | None:
    """n ETH/UCY planning problems as guidance inputs (as shine_train.candidates builds them:
    start at
    the origin, the human's start velocity, 5 goals with costs |offset| m, neighbours' recorded
    futures, radius 0.45 m), n / 5 (rounded up) from each test scene, then n of them at random;
    neighbour slots cut to the most any picked problem has (nearest first: exact). None when
    the data is missing."""
    from shine_jax.errors import DataError
    from shine_train import eth_ucy
    from shine_train import problems as tp

    root = eth_ucy.resolve_data_dir(data_dir)
    if not all((root / name).is_file() for name in eth_ucy.FILES):
        return None
    try:
        probs = eth_ucy_problems(rng, math.ceil(n / len(eth_ucy.SCENES)), data_dir)
    except (DataError, OSError):
        return None
    probs = probs.take(np.sort(rng.choice(len(probs), min(n, len(probs)), replace=False)))
    cap = max(1, int(probs.neighbour_mask.sum(1).max()))
    b = len(probs)
    return {"start": np.zeros((b, 2), np.float32),
            "start_velocity": probs.start_velocity.astype(np.float32),
            "goals": probs.goals.astype(np.float32),
            "goal_costs": np.broadcast_to(np.linalg.norm(tp.GOAL_OFFSETS, axis=-1),
                                          (b, len(tp.GOAL_OFFSETS))).astype(np.float32),
            "obstacles": probs.neighbour_future[:, :cap].astype(np.float32),
            "obstacle_radii": np.full((b, cap), tp.RADIUS, np.float32),
            "obstacle_mask": probs.neighbour_mask[:, :cap].copy()}


def family_config(family: str):
    """The family's default GuidanceConfig."""
    from shine_jax import guidance

    if family == "corridor":
        from shine_jax.planner import PlannerConfig

        return PlannerConfig().guidance
    if family == "eth_ucy":
        return guidance.GuidanceConfig.training()
    return guidance.GuidanceConfig()


def family_scenes(family: str, n: int, seed: int, config, args) -> dict[str, np.ndarray] | None:
    """The scenes of a family (dict of ARGS stacked over scenes); None when unavailable."""
    rng = np.random.default_rng([seed, zlib.crc32(family.encode())])
    if family == "crossing":
        return crossing_scenes(rng, n, config)
    if family == "head_on":
        return head_on_scenes(rng, n, config)
    if family.startswith("crowd"):
        return crowd_scenes(rng, n, config, int(family[len("crowd"):]))
    if family == "corridor":
        return corridor_scenes(rng, n, seed=seed, episodes=args.corridor_episodes,
                               every_s=args.snapshot_every, cache=args.oracle_cache, progress=True)
    if family == "eth_ucy":
        return eth_ucy_scenes(rng, n, args.data_dir)
    raise ValueError(f"unknown family {family!r}")


# --- planning -------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def _batched(config):
    """jit(vmap(plan)) over (keys, *ARGS) for one config: (h, valid, cost, n_valid, h_common),
    h_common the common labels (common_h against the scene's common_line)."""
    import jax

    from shine_jax import guidance

    def one(key, start, v0, goals, goal_costs, obstacles, radii, mask):
        r = guidance.plan(key, start=start, start_velocity=v0, goals=goals,
                          goal_costs=goal_costs, obstacles=obstacles, obstacle_radii=radii,
                          config=config, obstacle_mask=mask)
        line = common_line(start, goals, goal_costs, obstacles.shape[-2] - 1)
        h_common = common_h(r.paths, r.valid, line.astype(r.paths.dtype),
                            obstacles.astype(r.paths.dtype), mask)
        return r.h, r.valid, r.length + r.goal_cost, r.n_valid, h_common

    return jax.jit(jax.vmap(one))


def run_plans(config, scenes: dict[str, np.ndarray], keys, scene_index: np.ndarray, chunk: int
              ) -> tuple[tuple[np.ndarray, ...], float, float]:
    """Plan scene scene_index[i] with keys[i] for every i, in jitted chunks of `chunk` plans (the
    last one padded). Returns ((h (P, K, M), valid (P, K), cost (P, K), n_valid (P,), h_common
    (P, K, M)), compile seconds, run seconds after compilation)."""
    import jax

    total = len(scene_index)
    c = max(1, min(chunk, total))
    keys = np.asarray(jax.random.key_data(keys) if jax.dtypes.issubdtype(
        keys.dtype, jax.dtypes.prng_key) else keys)
    f = _batched(config)

    def args_of(idx):
        return (keys[idx],) + tuple(scenes[name][scene_index[idx]] for name in ARGS)

    t0 = time.perf_counter()
    compiled = f.lower(*args_of(np.arange(c))).compile()
    compile_s = time.perf_counter() - t0
    parts, run_s = [], 0.0
    for lo in range(0, total, c):
        idx = np.resize(np.arange(lo, min(lo + c, total)), c)
        a = jax.device_put(args_of(idx))
        jax.block_until_ready(a)
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*a))
        run_s += time.perf_counter() - t0
        parts.append([np.asarray(x)[:min(c, total - lo)] for x in out])
    return tuple(np.concatenate(p) for p in zip(*parts, strict=True)), compile_s, run_s


# --- oracle ---------------------------------------------------------------------------------------


def _save_npz(path: Path, arrays: dict) -> None:
    from shine_jax.atomic import write_bytes

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(path, buf.getvalue())


def oracle_digest(scenes: dict[str, np.ndarray], configs: dict) -> str:
    """Short digest of ORACLE_FORMAT, the scene arrays and the oracle configs (part of the cache
    key)."""
    h = hashlib.sha1()
    h.update(f"class_coverage oracle format {ORACLE_FORMAT}".encode())
    for name in ARGS:
        h.update(np.ascontiguousarray(scenes[name]).tobytes())
    h.update(repr(sorted((k, repr(v)) for k, v in configs.items())).encode())
    return h.hexdigest()[:12]


def pack_oracle(unions: list[dict], found_by: list[dict], m: int, suffix: str = ""
                ) -> dict[str, np.ndarray]:
    """Arrays of per-scene oracles: classes (S, C, M) int16, costs (S, C) (inf padding),
    found_by (S, C) uint8 bit v: found by oracle planner v, count (S,); each name + suffix (the
    common-label union is packed with suffix COMMON beside the own-label one)."""
    s = len(unions)
    c = max([len(u) for u in unions] + [1])
    classes = np.zeros((s, c, m), np.int16)
    costs = np.full((s, c), np.inf)
    bits = np.zeros((s, c), np.uint8)
    for i, u in enumerate(unions):
        for j, (key, cost) in enumerate(sorted(u.items(), key=lambda kv: (kv[1], kv[0]))):
            classes[i, j] = key
            costs[i, j] = cost
            bits[i, j] = found_by[i][key]
    return {"classes" + suffix: classes, "costs" + suffix: costs, "found_by" + suffix: bits,
            "count" + suffix: np.array([len(u) for u in unions], np.int64)}


def unpack_oracle(arrays: dict, suffix: str = "") -> list[dict[tuple[int, ...], float]]:
    """pack_oracle's arrays (names + suffix) back to one {class: cost} dict per scene."""
    classes, costs = arrays["classes" + suffix], arrays["costs" + suffix]
    return [{tuple(int(x) for x in classes[i, j]): float(costs[i, j]) for j in range(int(n))}
            for i, n in enumerate(arrays["count" + suffix])]


def compute_oracle(scenes: dict[str, np.ndarray], configs: dict, n_keys: int, key, chunk: int,
                   bar=None) -> dict[str, np.ndarray]:
    """The oracle of every scene: union over the configs {name: GuidanceConfig} and n_keys keys
    (key folded with the planner's and the key's index, split over scenes) of the returned
    classes, with their least cost, under own and under common labels (pack_oracle's arrays,
    those of the common labels with suffix COMMON, plus seconds)."""
    import jax

    n, m = scenes["obstacles"].shape[:2]
    unions: dict[str, list[dict]] = {"": [{} for _ in range(n)], COMMON: [{} for _ in range(n)]}
    found_by: dict[str, list[dict]] = {"": [{} for _ in range(n)],
                                       COMMON: [{} for _ in range(n)]}
    seconds = 0.0
    for v, config in enumerate(configs.values()):
        for j in range(n_keys):
            keys = jax.random.split(jax.random.fold_in(jax.random.fold_in(key, v), j), n)
            t0 = time.perf_counter()
            (h, valid, cost, _, h_common), _, _ = run_plans(config, scenes, keys, np.arange(n),
                                                             chunk)
            seconds += time.perf_counter() - t0
            for suffix, labels in (("", h), (COMMON, h_common)):
                for i in range(n):
                    oracle_union((labels[i], valid[i], cost[i]), into=unions[suffix][i])
                    for c in class_keys(labels[i], valid[i]):
                        found_by[suffix][i][c] = found_by[suffix][i].get(c, 0) | (1 << v)
            if bar is not None:
                bar.update(1)
    out = {**pack_oracle(unions[""], found_by[""], m),
           **pack_oracle(unions[COMMON], found_by[COMMON], m, COMMON)}
    out["seconds"] = np.array(seconds)
    return out


# --- evaluation and report ------------------------------------------------------------------------


def evaluate(found: list[list[list]], oracles: list[dict], k: int, seed: int = 0) -> dict:
    """Family row from found[scene][key] (distinct classes of each evaluated plan) and the
    per-scene oracles: means over scenes and keys with bootstrap intervals over scenes."""
    per = {"recall": [], "n": [], "multi": [], "three": [], "outside": []}
    returned, outside = 0, 0
    for plans, oracle in zip(found, oracles, strict=True):
        rows = [plan_metrics(f, oracle, k) for f in plans]
        per["recall"].append(np.mean([r["recall"] for r in rows]))
        per["n"].append(np.mean([r["n"] for r in rows]))
        per["multi"].append(np.mean([r["n"] > 1 for r in rows]))
        per["three"].append(np.mean([r["n"] >= 3 for r in rows]))
        returned += sum(r["n"] for r in rows)
        outside += sum(r["outside"] for r in rows)
    arr = {name: np.asarray(v, np.float64) for name, v in per.items()}
    counts = np.array([len(o) for o in oracles])

    def stat(name):
        x = arr[name]
        x = x[np.isfinite(x)]
        mean = float(x.mean()) if len(x) else math.nan
        return mean, list(bootstrap_interval(arr[name], seed))

    row = {"scenes": len(oracles), "scenes_with_oracle": int(np.sum(counts > 0)), "k": k,
           "oracle_classes_mean": float(counts.mean()) if len(counts) else math.nan,
           "oracle_classes_min": int(counts.min()) if len(counts) else 0,
           "oracle_classes_max": int(counts.max()) if len(counts) else 0,
           "returned_outside_oracle": outside / returned if returned else math.nan}
    for name, label in (("recall", "recall_at_k"), ("n", "mean_classes_returned"),
                        ("multi", "share_more_than_one"), ("three", "share_3_plus")):
        row[label], row[label + "_ci"] = stat(name)
    return row


def evaluate_labellings(found: list[list[list]], oracles: list[dict],
                        found_common: list[list[list]], oracles_common: list[dict], k: int,
                        seed: int = 0) -> dict:
    """evaluate() under own labels (found, oracles) and under common labels (found_common,
    oracles_common): one row, the common figures under the own names + COMMON (intervals
    NAME_common_ci; "scenes", "k" and "scenes_with_oracle" once: the same for both)."""
    row = evaluate(found, oracles, k, seed)
    for name, value in evaluate(found_common, oracles_common, k, seed).items():
        if name in ("scenes", "k", "scenes_with_oracle"):
            continue
        row[name[:-3] + COMMON + "_ci" if name.endswith("_ci") else name + COMMON] = value
    return row


def _fmt(x, digits: int = 2) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _ci(row: dict, name: str) -> str:
    lo, hi = row[name + "_ci"]
    return f"{_fmt(row[name])} [{_fmt(lo)}, {_fmt(hi)}]"


def markdown_table(rows: list[dict]) -> str:
    """The markdown table of the family rows (see the module docstring for the columns)."""
    lines = ["| family | scenes | oracle classes (mean) | recall@K [95%] | recall@K common [95%]"
             " | mean classes returned [95%] | share >1 class [95%] | share >=3 [95%] | ms per "
             "plan batched |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['family']} | {r['scenes']} | {_fmt(r['oracle_classes_mean'])} | "
                     f"{_ci(r, 'recall_at_k')} (K={r['k']}) | {_ci(r, 'recall_at_k' + COMMON)} | "
                     f"{_ci(r, 'mean_classes_returned')} | "
                     f"{_ci(r, 'share_more_than_one')} | {_ci(r, 'share_3_plus')} | "
                     f"{_fmt(r['ms_per_plan_batched'], 3)} |")
    return "\n".join(lines) + "\n"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--families", nargs="+", choices=FAMILIES, default=list(FAMILIES))
    p.add_argument("--scenes", type=int, help="scenes per family (64; quick 4)")
    p.add_argument("--keys", type=int, help="evaluated keys per scene (4; quick 2)")
    p.add_argument("--oracle-keys", type=int, help="keys per oracle planner (16; quick 2)")
    p.add_argument("--oracle-samples", type=int, help="oracle n_samples (2048; quick 256)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="smoke run: the quick sizes")
    p.add_argument("--oracle-cache", type=Path, default=None,
                   help="directory of the cached oracles and corridor snapshots (default "
                        "DIR/cache)")
    p.add_argument("--chunk", type=int, default=256, help="evaluated plans per jitted call")
    p.add_argument("--oracle-chunk", type=int, default=16, help="oracle plans per jitted call")
    p.add_argument("--corridor-episodes", type=int,
                   help="closed-loop episodes for the corridor snapshots (8; quick 2)")
    p.add_argument("--snapshot-every", type=float, default=2.0, help="s between snapshots")
    p.add_argument("--data-dir", default=None, help="ETH/UCY data (default $SHINE_DATA)")
    # the tree is recorded; --set planner.guidance.X edits every family's evaluated planner
    add_config_arguments(p)
    args = p.parse_args(argv)
    for name, value in (QUICK if args.quick else SIZES).items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    for name in ("scenes", "keys", "oracle_keys", "oracle_samples", "chunk", "oracle_chunk",
                 "corridor_episodes"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not args.snapshot_every > 0:
        p.error("--snapshot-every must be > 0")
    if args.oracle_cache is None:
        args.oracle_cache = args.out / "cache"
    return args


def _fail(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(argv=None) -> int:
    args = parse_args(argv)
    from shine_cli.config import offline_base

    tree = resolve(args, offline_base())
    from shine_jax import guidance

    try:
        overrides = guidance_overrides(tree.planner)
        evaluated = {f: apply_overrides(family_config(f), overrides) for f in args.families}
    except ValueError as e:
        _fail(str(e))
    import jax
    from tqdm import tqdm

    root = jax.random.PRNGKey(args.seed)
    report = {
        "benchmark": "class_coverage", "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind, "backend": jax.default_backend(),
        "jax": jax.__version__, "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "guidance_overrides": overrides, "config": config_dict(tree), "oracle_size": ORACLE_SIZE,
        "definitions": {
            "class": "GuidanceResult.h rounded to integers, valid slots only (own labels: "
                     "relative to the straight line to the path's own goal)",
            "class_common": "homology.relative_h(path, line) * mask rounded, valid slots only, "
                            "line = the straight line from the start to the goal of least "
                            "|goal - start| + goal cost (one per scene); figures NAME_common",
            "cost": "J_len + goal cost: GuidanceResult.length + goal_cost (m)",
            "oracle": "union over oracle planners and oracle keys of the returned classes, each "
                      "with its least cost (one union per labelling)",
            "recall_at_k": "returned classes among the oracle's min(K, n) cheapest (ties at the "
                           "K-th count, hits capped) / min(K, n); K = evaluated n_paths",
            "intervals": "95 % percentile bootstrap over scenes",
            "ms_per_plan_batched": "jit(vmap(plan)) wall time after compilation / plans"},
        "families": {}, "rows": [], "skipped": {}}
    rows = []
    bar = tqdm(args.families, desc="families", unit="family")
    for family in bar:
        bar.set_postfix_str(family)
        base = family_config(family)
        scenes = family_scenes(family, args.scenes, args.seed, base, args)
        if scenes is None:
            note = "ETH/UCY data not found (set SHINE_DATA or --data-dir)"
            tqdm.write(f"{family}: skipped: {note}")
            report["skipped"][family] = note
            continue
        n_scenes, m = scenes["obstacles"].shape[:2]
        fam_id = zlib.crc32(family.encode()) & 0x7FFFFFFF
        configs = oracle_configs(base, args.oracle_samples)
        digest = oracle_digest(scenes, configs)
        path = args.oracle_cache / (f"oracle_v{ORACLE_FORMAT}_{family}_s{n_scenes}_seed"
                                    f"{args.seed}_k{args.oracle_keys}_n{args.oracle_samples}_{digest}.npz")
        if path.is_file():
            with np.load(path) as z:
                packed = {k: z[k] for k in z.files}
            oracle_s = "cached"
        else:
            inner = tqdm(total=len(configs) * args.oracle_keys, desc=f"{family} oracle",
                         unit="key", leave=False)
            packed = compute_oracle(scenes, configs, args.oracle_keys,
                                    jax.random.fold_in(jax.random.fold_in(root, 1), fam_id),
                                    args.oracle_chunk, inner)
            inner.close()
            _save_npz(path, packed)
            oracle_s = round(float(packed["seconds"]), 2)
        oracles = unpack_oracle(packed)
        oracles_common = unpack_oracle(packed, COMMON)

        config = evaluated[family]
        keys = jax.random.split(jax.random.fold_in(jax.random.fold_in(root, 2), fam_id),
                                n_scenes * args.keys)
        scene_index = np.repeat(np.arange(n_scenes), args.keys)
        (h, valid, _, n_valid, h_common), compile_s, run_s = run_plans(
            config, scenes, keys, scene_index, args.chunk)
        found = scene_classes(h, valid, args.keys)
        found_common = scene_classes(h_common, valid, args.keys)
        by_planner = {
            "oracle_classes_by_planner" + suffix: {
                name: float(np.mean(np.sum((packed["found_by" + suffix] >> v) & 1, axis=1)))
                for v, name in enumerate(configs)} for suffix in ("", COMMON)}
        row = {"family": family, "pedestrians": int(m), "goals": int(scenes["goals"].shape[1]),
               "keys": args.keys,
               **evaluate_labellings(found, oracles, found_common, oracles_common,
                                     config.n_paths, args.seed),
               "mean_n_valid": float(np.mean(n_valid)), **by_planner,
               "ms_per_plan_batched": 1e3 * run_s / len(scene_index),
               "plans": len(scene_index), "compile_s": round(compile_s, 2),
               "oracle_seconds": oracle_s, "oracle_cache": str(path)}
        rows.append(row)
        report["families"][family] = {
            "evaluated_config": dataclasses.asdict(config),
            "oracle_configs": {k: dataclasses.asdict(v) for k, v in configs.items()}}
        tqdm.write(f"{family}: recall@{row['k']} {_ci(row, 'recall_at_k')} (common "
                   f"{_ci(row, 'recall_at_k' + COMMON)}), classes "
                   f"{_fmt(row['mean_classes_returned'])} (common "
                   f"{_fmt(row['mean_classes_returned' + COMMON])}), oracle "
                   f"{_fmt(row['oracle_classes_mean'])} (common "
                   f"{_fmt(row['oracle_classes_mean' + COMMON])}), outside oracle "
                   f"{_fmt(row['returned_outside_oracle'], 3)}, "
                   f"{_fmt(row['ms_per_plan_batched'], 3)} ms/plan")
    bar.close()
    report["rows"] = rows
    table = markdown_table(rows)
    header = (f"Class coverage (`{PROG}`), {report['date']}, {report['device_kind']}, seed "
              f"{args.seed}, {args.keys} keys per scene, oracle {args.oracle_keys} keys x "
              f"{args.oracle_samples} samples per oracle planner "
              f"({', '.join(oracle_configs(guidance.GuidanceConfig(), 1))}); guidance "
              f"settings {json.dumps(overrides)}.\n\n")
    write_report(args.out, "class_coverage.json", report)
    from shine_jax.atomic import write_text

    write_text(args.out / "class_coverage.md", header + table)
    print(f"wrote {args.out / 'class_coverage.md'}")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
