"""Benchmark of the MPC local planner: latency, batched throughput and quality against SLSQP.

    python -m benchmarks.mpc --out DIR [--quick] [--single-thread] [--quality N]
                             [--set KEY=VALUE ...] [--config FILE] [--print-config]

The MPC is the config tree's planner.mpc (docs/config.md), e.g. --set planner.mpc.half_planes=true
for T-MPC's half-plane constraints.

Writes DIR/mpc.json with
- latency: median and p99 ms per ``shine_jax.mpc.solve`` of one problem (M = 12 pedestrians,
  N = 30 stages; random crowds from ``mpc_problems.random_problem``) on the CPU after
  compilation, with the Gauss-Newton iterations used (reference: 40-45 ms budget for the
  commercial solver; target 5 ms);
- throughput: solves/s of a vmapped solve at each batch size on the default jax device, with the
  feasibility rate and iterations of the batch, under the batch schedules `shine bench` runs on
  that backend (the tree's `run` section, "auto": on a GPU the fixed schedule and stage unroll 5,
  on the CPU the adaptive one; `--set run.mpc_schedule=adaptive` measures the other);
- quality: ``mpc_problems.compare_with_slsqp`` on --quality problems (feasibility rate,
  optimality gap of SLSQP started from our solution, iterations).
--single-thread restricts XLA's CPU backend to one thread (set before jax is imported).
"""

from __future__ import annotations

import argparse
import dataclasses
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
    p = argparse.ArgumentParser(prog="python -m benchmarks.mpc",
                                description="Benchmark shine_jax.mpc.solve.")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--quick", action="store_true", help="small sizes, a smoke run")
    p.add_argument("--single-thread", action="store_true",
                   help="one XLA CPU thread (set before jax is imported)")
    p.add_argument("--problems", type=int, default=200, help="timed single solves (distinct)")
    p.add_argument("--batches", type=int, nargs="+", default=[1000, 16000])
    p.add_argument("--repeats", type=int, default=3, help="timed calls per batch size")
    p.add_argument("--quality", type=int, default=100,
                   help="problems compared with SLSQP (0: skip)")
    p.add_argument("--seed", type=int, default=0)
    add_config_arguments(p)
    args = p.parse_args(argv)
    if args.quick:
        args.problems, args.batches, args.repeats = 30, [256], 1
        args.quality = min(args.quality, 10)
    return args


def _percentiles(ms):
    import numpy as np

    ms = np.asarray(ms)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean())}


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.single_thread:
        limit_xla_to_one_thread()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.mpc_problems import compare_with_slsqp, random_problem
    from shine_cli.config import Config, offline_base
    from shine_jax import mpc

    tree = resolve(args, offline_base())
    config = tree.planner.mpc  # one robot's solve: the latency and the quality
    # a batch as `shine bench` runs it: the backend's batch schedules (run.*: "auto")
    batch_config = resolve(args, Config()).planner.mpc
    make = jax.jit(lambda k: random_problem(k, config))
    make_batch = jax.jit(jax.vmap(lambda k: random_problem(k, config)))
    key = jax.random.PRNGKey(args.seed)
    out = {
        "jax": jax.__version__, "python": platform.python_version(),
        "default_device": str(jax.devices()[0]), "single_thread": args.single_thread,
        "config": config_dict(tree), "mpc_config": dataclasses.asdict(config),
        "batch_mpc_config": dataclasses.asdict(batch_config), "latency": {},
        "throughput": [], "quality": None,
    }

    # Latency of one solve on the CPU (each call a different problem; compile excluded).
    cpu = jax.devices("cpu")[0]
    keys = jax.random.split(jax.random.fold_in(key, 0), args.problems)
    with jax.default_device(cpu):
        solve = jax.jit(lambda p: mpc.solve(p, config))
        problems = [jax.device_put(make(k), cpu) for k in keys]
        jax.block_until_ready(solve(problems[0]))
        ms, iters, feas = [], [], []
        for p in problems:
            t0 = time.perf_counter()
            s = jax.block_until_ready(solve(p))
            ms.append(1e3 * (time.perf_counter() - t0))
            iters.append(int(s.iterations))
            feas.append(bool(s.feasible))
    out["latency"] = {"device": str(cpu), "problems": args.problems, **_percentiles(ms),
                      "iterations_mean": float(np.mean(iters)),
                      "iterations_max": int(np.max(iters)), "feasible_rate": float(np.mean(feas))}
    print(f"latency (cpu): median {out['latency']['median_ms']:.2f} ms, "
          f"p99 {out['latency']['p99_ms']:.2f} ms, {np.mean(iters):.1f} iterations", flush=True)

    # Batched throughput on the default device.
    solve_batch = jax.jit(jax.vmap(lambda p: mpc.solve(p, batch_config)))
    for b in args.batches:
        batch = make_batch(jax.random.split(jax.random.fold_in(key, b), b))
        t0 = time.perf_counter()
        sols = jax.block_until_ready(solve_batch(batch))
        first = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(solve_batch(batch))
            times.append(time.perf_counter() - t0)
        sec = float(np.median(times))
        row = {"batch": b, "device": str(jax.devices()[0]), "schedule": batch_config.schedule,
               "stage_unroll": batch_config.stage_unroll, "seconds": sec,
               "solves_per_s": b / sec, "first_call_s": first,
               "feasible_rate": float(jnp.mean(sols.feasible)),
               "iterations_mean": float(jnp.mean(sols.iterations)),
               "iterations_max": int(jnp.max(sols.iterations))}
        out["throughput"].append(row)
        print(f"batch {b} ({batch_config.schedule} schedule): {row['solves_per_s']:.0f} "
              f"solves/s, feasible {row['feasible_rate']:.3f}", flush=True)

    # Quality against scipy SLSQP.
    if args.quality:
        with jax.default_device(cpu):
            problems = make_batch(jax.random.split(jax.random.fold_in(key, 1), args.quality))
            out["quality"] = compare_with_slsqp(problems, config)
        q = out["quality"]
        print(f"quality ({q['n_problems']}): feasible {q['feasible_rate']:.3f}, gap median "
              f"{q['gap_median']:.4f} max {q['gap_max']:.4f}, iterations "
              f"{q['iterations_mean']:.1f} (SLSQP {q['slsqp_iterations_mean']:.1f})", flush=True)

    write_report(args.out, "mpc.json", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
