"""Where the batched closed-loop step spends its time: component timings at one batch size.

    python -m benchmarks.step_profile --out DIR [--episodes 4096]
        [--items mpc:adaptive,mpc:fixed,shine:adaptive,shine:fixed,shine:nompc]

The observations are the corridor of `shine bench` (seed 0, 12 pedestrians) 2 s in, driven by the
Social Force robot: one per episode. Each item is `part:variant`:
- part `mpc`: `mpc.solve` vmapped over the episodes' problems (straight-line reference, constant
  velocity predictions); part `lmpcc` / `gmpcc` / `shine`: the whole planner step, vmapped, from
  the state after one step (warm starts in place).
- variant `adaptive` (MPCConfig's default), `fixed` or `fixedN` (schedule="fixed" with
  stage_unroll=N), `nompc` (one solver iteration, no multi-start: the step without the
  solver), `nobackup` (adaptive, PlannerConfig.unguided_backup off) or `parallel` /
  `parallelN` (fixed, with backup_schedule="parallel": what `shine bench` runs on a GPU;
  stage_unroll=N).
Per item: the first call (compile + run) and the median of --repeats timed calls, in ms per
batch. Writes DIR/step_profile.json after every item (partial results survive a timeout).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from datetime import date
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report
from shine_jax.kinds import KINDS

PARTS = ("mpc", *KINDS)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.step_profile",
                                description="Component timings of the batched planner step.")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--episodes", type=int, default=4096, help="batch size (default: 4096)")
    p.add_argument("--items", default="mpc:adaptive,mpc:fixed,shine:adaptive,shine:fixed,"
                                      "shine:nompc",
                   help="comma-separated part:variant (see the module docstring)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per item")
    add_config_arguments(p)
    args = p.parse_args(argv)
    items = [i for i in args.items.split(",") if i]
    for item in items:
        part, _, variant = item.partition(":")
        if part not in PARTS or not _variant_ok(variant):
            p.error(f"bad item {item!r}; use part:variant with part in {','.join(PARTS)} and "
                    "variant adaptive, fixed[N], nompc, nobackup or parallel[N]")
    if args.episodes < 1 or args.repeats < 1:
        p.error("--episodes and --repeats must be positive")
    args.items = items
    return args


def _variant_ok(variant: str) -> bool:
    if variant in ("adaptive", "fixed", "nompc", "nobackup", "parallel"):
        return True
    for stem in ("fixed", "parallel"):
        n = variant[len(stem):]
        if variant.startswith(stem) and n.isdigit() and int(n) >= 1:
            return True
    return False


def mpc_config(variant: str, base=None):
    """The MPCConfig of a variant over base (None: MPCConfig())."""
    from shine_jax import mpc

    base = mpc.MPCConfig() if base is None else base
    if variant in ("adaptive", "nobackup"):
        return base
    if variant == "nompc":
        return dataclasses.replace(base, outer_iterations=1, inner_iterations=1,
                                   warm_start_offsets=(), warm_start_brake=False)
    digits = variant[len("parallel" if variant.startswith("parallel") else "fixed"):]
    return dataclasses.replace(base, schedule="fixed", stage_unroll=int(digits or 1))


def corridor_observations(n: int, row: int = 40):
    """Observations (leading axis n) of the corridor at control step `row`."""
    from shine_jax import planner as pl
    from shine_sim import env
    from shine_sim.evaluation import bench

    scenarios = env.make_scenarios("corridor", 0, n, 12)
    traj = env.run_batch(bench.make_planner("social_force"), scenarios,
                         env.EnvConfig(timeout_steps=row + 1))
    return pl.Observation(robot_pose=traj.robot_pose[:, row],
                          robot_velocity=traj.robot_velocity[:, row], goal=traj.goal,
                          pedestrian_positions=traj.pedestrian_positions[:, row],
                          pedestrian_velocities=traj.pedestrian_velocities[:, row],
                          pedestrian_mask=traj.pedestrian_mask)


def main(argv=None) -> int:
    args = parse_args(argv)
    from shine_cli.config import offline_base

    tree = resolve(args, offline_base())  # adaptive schedules: each item picks its own
    import jax
    import numpy as np

    from shine_jax import checkpoint, mpc
    from shine_jax import planner as pl

    report = {"date": date.today().isoformat(), "jax": jax.__version__,
              "python": platform.python_version(), "device": str(jax.devices()[0]),
              "device_kind": jax.devices()[0].device_kind, "episodes": args.episodes,
              "config": config_dict(tree), "items": {}}

    def timed(name, fn, *xs):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*xs))
        first = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*xs))
            times.append(time.perf_counter() - t0)
        row = {"first_call_s": round(first, 2), "ms": round(1000 * float(np.median(times)), 2)}
        report["items"][name] = row
        print(f"{name}: {row['ms']:.1f} ms per batch of {args.episodes} "
              f"(first call {first:.1f} s)", flush=True)
        write_report(args.out, "step_profile.json", report)

    obs = corridor_observations(args.episodes)
    base = tree.planner

    def problem(o):  # the planner's predict stage and its MPC problem
        return pl.mpc_problem(base, pl.predict(base, pl.initial_state(base, o), o))

    problems = jax.jit(jax.vmap(problem))(obs)
    params = None
    for item in args.items:
        part, _, variant = item.partition(":")
        cfg = mpc_config(variant, base.mpc)
        if part == "mpc":
            timed(item, jax.jit(jax.vmap(lambda p, c=cfg: mpc.solve(p, c))), problems)
            continue
        if part == "shine" and params is None:
            params = checkpoint.load_shipped("all")[0]
        planner = pl.Planner(dataclasses.replace(base, kind=part, mpc=cfg,
                                                 unguided_backup=variant != "nobackup",
                                                 backup_schedule="parallel"
                                                 if variant.startswith("parallel") else "cond"),
                             params if part == "shine" else None)
        step = jax.jit(jax.vmap(planner.step))
        _, state, _ = step(jax.jit(jax.vmap(planner.init))(obs), obs)
        timed(item, step, state, obs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
