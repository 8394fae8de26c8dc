"""Benchmark of the guidance planner: latency, classes found and batched throughput.

    python -m benchmarks.guidance --out DIR [--quick] [--single-thread]
                                  [--set KEY=VALUE ...] [--config FILE] [--print-config]

Writes DIR/guidance.json with
- latency: median and p99 ms per plan for one scene after compilation, for each pedestrian count
  M and sample budget (random crowds, one goal; see `scene`);
- classes: mean number of classes returned (and found by the roadmap) per sample budget, for the
  reference Visibility-PRM alone (bridge_partners=0) and with bridge candidates, with the time per
  plan, on random crowds and on a two-pedestrian crossing;
- throughput: plans/s of a vmapped plan at several batch sizes on the default jax device.
--single-thread restricts XLA's CPU backend to one thread (for the one-core latency target); it
must be given on the command line because it is applied before jax is imported. The base
guidance config is the config tree's planner.guidance (docs/config.md; --samples sweeps its
n_samples).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

from benchmarks.common import (
    add_config_arguments,
    config_dict,
    limit_xla_to_one_thread,
    resolve,
    write_report,
)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.guidance",
                                description="Benchmark shine_jax.guidance.plan.")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--quick", action="store_true", help="small sizes, a smoke run")
    p.add_argument("--single-thread", action="store_true",
                   help="one XLA CPU thread (set before jax is imported)")
    p.add_argument("--pedestrians", type=int, nargs="+", default=[4, 12, 24, 48])
    p.add_argument("--samples", type=int, nargs="+", default=[32, 64, 128, 256])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 256, 4096])
    p.add_argument("--repeats", type=int, default=200, help="timed single plans per setting")
    p.add_argument("--class-scenes", type=int, default=256, help="scenes per classes row")
    p.add_argument("--seed", type=int, default=0)
    add_config_arguments(p)
    args = p.parse_args(argv)
    if args.quick:
        args.pedestrians, args.samples, args.batches = [12], [32, 64], [1, 64]
        args.repeats, args.class_scenes = 20, 32
    return args


def scene(rng, m: int, n: int, dt: float):
    """A random crowd around the robot's route: start (0, 0) with velocity (1, 0), goal (6, 0)
    (1 m/s on average, v_max 1.5), M pedestrians at constant velocity (speed ~ N(1.3, 0.3) m/s,
    random heading) starting in [-1, 9] x [-4, 4] m, at least 1.5 m from the start. Returns numpy
    arrays (start, v0, goals, goal_costs, obstacles, radii)."""
    import numpy as np

    t = np.arange(n + 1) * dt
    p0 = rng.uniform([-1.0, -4.0], [9.0, 4.0], (m, 2))
    near = np.linalg.norm(p0, axis=-1) < 1.5
    p0[near] += 1.5 * p0[near] / np.maximum(np.linalg.norm(p0[near], axis=-1, keepdims=True), 1e-3)
    heading = rng.uniform(-np.pi, np.pi, m)
    speed = np.clip(rng.normal(1.3, 0.3, m), 0.3, 2.0)
    vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    obstacles = p0[:, None] + vel[:, None] * t[None, :, None]
    return (np.zeros(2), np.array([1.0, 0.0]), np.array([[6.0, 0.0]]), np.zeros(1),
            obstacles.astype(np.float32), np.full(m, 0.3, np.float32))


def crossing(n: int, dt: float):
    """Two pedestrians crossing the robot's 5 m route (the test scene with >= 3 classes)."""
    import numpy as np

    t = np.arange(n + 1) * dt
    p1 = np.stack([1.7 + 0 * t, -2.2 + t], -1)
    p2 = np.stack([3.3 + 0 * t, 3.8 - t], -1)
    return (np.zeros(2), np.array([1.0, 0.0]), np.array([[5.0, 0.0]]), np.zeros(1),
            np.stack([p1, p2]).astype(np.float32), np.full(2, 0.3, np.float32))


def _stack(scenes):
    import numpy as np

    return tuple(np.stack(x) for x in zip(*scenes, strict=True))


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.single_thread:
        limit_xla_to_one_thread()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from shine_cli.config import offline_base
    from shine_jax import guidance

    tree = resolve(args, offline_base())
    args.out.mkdir(parents=True, exist_ok=True)
    base = tree.planner.guidance
    n, dt = base.horizon_steps, base.dt
    rng = np.random.default_rng(args.seed)
    key0 = jax.random.PRNGKey(args.seed)

    def plan_scene(key, start, v0, goals, goal_costs, obstacles, radii, *, config):
        return guidance.plan(key, start=start, start_velocity=v0, goals=goals,
                             goal_costs=goal_costs, obstacles=obstacles, obstacle_radii=radii,
                             config=config)

    def batched(config):
        return jax.jit(jax.vmap(lambda k, *a: plan_scene(k, *a, config=config)))

    report = {
        "device": str(jax.devices()[0]), "backend": jax.default_backend(),
        "jax": jax.__version__, "python": platform.python_version(),
        "machine": platform.machine(), "cpu_count": os.cpu_count(),
        "single_thread": args.single_thread, "config": config_dict(tree),
        "guidance_config": dataclasses.asdict(base),
        "latency": [], "classes": [], "throughput": [],
    }

    # --- latency of one plan ----------------------------------------------------------------
    one = jax.jit(plan_scene, static_argnames="config")
    for m in args.pedestrians:
        scenes = [scene(rng, m, n, dt) for _ in range(args.repeats)]
        for s in args.samples:
            cfg = dataclasses.replace(base, n_samples=s)
            t0 = time.perf_counter()
            jax.block_until_ready(one(key0, *map(jnp.asarray, scenes[0]), config=cfg))
            compile_s = time.perf_counter() - t0
            times, n_valid = [], []
            for i, sc in enumerate(scenes):
                a = [jnp.asarray(x) for x in sc]
                jax.block_until_ready(a)
                t0 = time.perf_counter()
                res = jax.block_until_ready(one(jax.random.fold_in(key0, i), *a, config=cfg))
                times.append(time.perf_counter() - t0)
                n_valid.append(int(res.n_valid))
            row = {"pedestrians": m, "samples": s, "compile_s": round(compile_s, 2),
                   "median_ms": 1e3 * float(np.median(times)),
                   "p99_ms": 1e3 * float(np.percentile(times, 99)),
                   "mean_paths": float(np.mean(n_valid))}
            report["latency"].append(row)
            print("latency", row, flush=True)

    # --- classes found vs samples, PRM alone and with bridges ----------------------------------
    sets = {"crowd12": _stack([scene(rng, 12, n, dt) for _ in range(args.class_scenes)]),
            "crossing": _stack([crossing(n, dt)] * args.class_scenes)}
    keys = jax.random.split(key0, args.class_scenes)
    for name, batch in sets.items():
        batch = tuple(jnp.asarray(x) for x in batch)
        for s in args.samples:
            for partners in (0, base.bridge_partners):
                cfg = dataclasses.replace(base, n_samples=s, bridge_partners=partners)
                f = batched(cfg)
                res = jax.block_until_ready(f(keys, *batch))
                t0 = time.perf_counter()
                jax.block_until_ready(f(keys, *batch))
                per_plan = (time.perf_counter() - t0) / args.class_scenes
                row = {"scenes": name, "samples": s, "bridge_partners": partners,
                       "mean_paths": float(jnp.mean(res.n_valid)),
                       "mean_classes_found": float(jnp.mean(res.n_classes)),
                       "frac_3plus": float(jnp.mean(res.n_valid >= 3)),
                       "batched_ms_per_plan": 1e3 * per_plan}
                report["classes"].append(row)
                print("classes", row, flush=True)

    # --- batched throughput on the default device --------------------------------------------
    f = batched(base)
    for b in args.batches:
        batch = tuple(jnp.asarray(x) for x in _stack([scene(rng, 12, n, dt) for _ in range(b)]))
        keys = jax.random.split(key0, b)
        t0 = time.perf_counter()
        jax.block_until_ready(f(keys, *batch))
        compile_s = time.perf_counter() - t0
        reps = max(3, min(50, int(2e4 // b)))
        t0 = time.perf_counter()
        for _ in range(reps):
            res = f(keys, *batch)
        jax.block_until_ready(res)
        dt_batch = (time.perf_counter() - t0) / reps
        row = {"batch": b, "pedestrians": 12, "samples": base.n_samples,
               "compile_s": round(compile_s, 2), "ms_per_batch": 1e3 * dt_batch,
               "plans_per_s": b / dt_batch}
        report["throughput"].append(row)
        print("throughput", row, flush=True)

    write_report(args.out, "guidance.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
