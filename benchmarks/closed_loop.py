"""Closed-loop throughput: corridor episodes per minute per planner, after compilation.

    python -m benchmarks.closed_loop --out DIR [--planners social_force,lmpcc,gmpcc,shine]
                                     [--episodes 50 4096] [--plant planar] [--repeats 1]
                                     [--mpc-schedule auto] [--stage-unroll N]
                                     [--backup-schedule auto]

For each planner and each episode count E, the E episodes of `shine bench`'s corridor (seed 0,
12 pedestrians, 30 s timeout, early exit) run as one batch (one chunk of E on the default jax
device): the first call compiles and runs, then --repeats timed calls give the steady rate
60 E / seconds. The batch runs until its slowest episode ends (a timeout runs all 600 steps).
Writes DIR/closed_loop.json (device, jax version, per-row compile and run seconds, episodes per
minute, success rate and the steps the batch ran) and prints one line per row. The reference ran
one episode at real time in Gazebo: at most about 2 episodes per minute (25 m at ~1 m/s).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from datetime import date
from pathlib import Path

from benchmarks.common import write_report

PLANNERS = ("social_force", "lmpcc", "gmpcc", "shine")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.closed_loop",
                                description="Corridor episodes per minute per planner.")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--planners", default=",".join(PLANNERS),
                   help="comma-separated, from " + ",".join(PLANNERS))
    p.add_argument("--episodes", type=int, nargs="+", default=[50, 4096],
                   help="batch sizes (episodes run as one batch)")
    p.add_argument("--plant", default="planar", choices=("planar", "kinematic", "wheels"))
    p.add_argument("--repeats", type=int, default=1, help="timed calls per row after a first "
                   "call (compile + run); 0: compile ahead of time, then one timed call")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mpc-schedule", default="auto", choices=("auto", "adaptive", "fixed"),
                   help="MPCConfig.schedule; auto: fixed on a GPU, adaptive on the CPU")
    p.add_argument("--stage-unroll", type=int, help="MPCConfig.stage_unroll (default: 5 on a "
                   "GPU, 1 on the CPU)")
    p.add_argument("--backup-schedule", default="auto", choices=("auto", "cond", "parallel"),
                   help="PlannerConfig.backup_schedule; auto: parallel on a GPU, cond on the CPU")
    p.add_argument("--timeout-steps", type=int, default=600,
                   help="episode length in control periods (600 = 30 s, the corridor's)")
    args = p.parse_args(argv)
    names = [n for n in args.planners.split(",") if n]
    bad = [n for n in names if n not in PLANNERS]
    if bad or not names:
        p.error(f"unknown planner(s) {','.join(bad) or '(none)'}; use {','.join(PLANNERS)}")
    if min(args.episodes) < 1 or args.repeats < 0 or (args.stage_unroll or 1) < 1 \
            or args.timeout_steps < 1:
        p.error("--episodes, --stage-unroll and --timeout-steps must be positive, --repeats "
                "at least 0")
    args.planners = names
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax
    import numpy as np

    from sim import bench, env
    from sim.scenarios import episode_keys

    config = env.EnvConfig(plant=args.plant, early_exit=True, timeout_steps=args.timeout_steps)
    auto = bench.batch_schedules()
    schedule = auto[0] if args.mpc_schedule == "auto" else args.mpc_schedule
    backup = auto[1] if args.backup_schedule == "auto" else args.backup_schedule
    unroll = auto[2] if args.stage_unroll is None else args.stage_unroll
    out = {"date": date.today().isoformat(), "jax": jax.__version__,
           "python": platform.python_version(), "device": str(jax.devices()[0]),
           "device_kind": jax.devices()[0].device_kind, "plant": args.plant,
           "timeout_steps": config.timeout_steps, "mpc_schedule": schedule,
           "backup_schedule": backup, "stage_unroll": unroll, "rows": []}
    for name in args.planners:
        planner = bench.make_planner(name, mpc_schedule=schedule,
                                     stage_unroll=unroll, backup_schedule=backup)
        for n in args.episodes:
            scenarios = env.make_scenarios("corridor", args.seed, n, 12)
            keys = jax.random.split(jax.random.fold_in(episode_keys(args.seed, 1)[0], 1), n)
            t0 = time.perf_counter()
            if args.repeats == 0:  # compile ahead of time, then one timed run
                run = env.compile_batch(planner, scenarios, config, keys)
            else:
                run = lambda s, k, p=planner: env.run_batch(p, s, config, k)  # noqa: E731
                jax.block_until_ready(run(scenarios, keys))
            first = time.perf_counter() - t0
            times = []
            for _ in range(max(args.repeats, 1)):
                t0 = time.perf_counter()
                traj = jax.block_until_ready(run(scenarios, keys))
                times.append(time.perf_counter() - t0)
            sec = float(np.median(times))
            row = {"planner": name, "episodes": n, "first_call_s": round(first, 2),
                   "run_s": round(sec, 3), "episodes_per_minute": round(60.0 * n / sec, 1),
                   "success_rate": float(np.mean(np.asarray(traj.reached_goal))),
                   "steps_run": int(np.max(np.asarray(traj.end_step)))}
            out["rows"].append(row)
            print(f"{name} x{n}: {row['episodes_per_minute']:.0f} episodes/min "
                  f"({sec:.1f} s; first call {first:.1f} s; success {row['success_rate']:.2f}; "
                  f"{row['steps_run']} steps)", flush=True)
            write_report(args.out, "closed_loop.json", out)  # keep partial results
    return 0


if __name__ == "__main__":
    sys.exit(main())
