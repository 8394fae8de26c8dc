"""Closed-loop throughput: corridor episodes per minute per planner, after compilation.

    python -m benchmarks.closed_loop --out DIR [--planners social_force,drl,lmpcc,gmpcc,shine]
                                     [--episodes 50 4096] [--repeats 1] [--seed 0]
                                     [--stream [--stream-steps 1200]]
                                     [--set KEY=VALUE ...] [--config FILE] [--print-config]

Settings go through the config tree (docs/config.md), e.g. --set env.plant=kinematic,
run.mpc_schedule=fixed, run.stage_unroll=5, run.backup_schedule=parallel,
planner.mpc.outer_iterations=16, planner.mpc.on_failure=least_violation,
planner.keep_previous_path=dwell, env.timeout_steps=600.

For each planner and each episode count E, the E episodes of `shine bench`'s scenario (the
tree's: corridor, seed 0, 12 pedestrians, 30 s timeout, early exit) run as one batch (one
chunk of E on the default jax device): the first call compiles and runs, then --repeats timed
calls give the steady rate 60 E / seconds. The batch runs until its slowest episode ends (a
timeout runs all 600 steps).
Writes DIR/closed_loop.json (device, jax version, per-row compile and run seconds, episodes per
minute, success and collision rates, the steps the batch ran and, for one batch, the motion and
passing figures of `shine_sim.evaluation.metrics.summarize` and the closed-loop guidance statistics
of `shine_sim.evaluation.metrics.summarize_guidance` ("guidance"; null without guidance), computed
after the timing; --stream rows have neither), for one batch also
DIR/episodes.csv (each episode's outcome and metrics, `shine_sim.evaluation.metrics.episodes_csv`:
runs on the same seed pair episode by episode), and prints one line per row. --stream: the E
episodes are E slots refilled from a pool of 6 E (`shine_sim.stream`), run for --stream-steps
control periods; the rate is 60 x finished episodes / seconds (no slot waits for the slowest).
The reference ran one episode at real time in Gazebo: at most about 2 episodes per minute
(25 m at ~1 m/s).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from datetime import date
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report

# The planner names are shine_sim.evaluation.bench's (drl: the shipped weights, or --set
# drl.weights=FILE).
from shine_sim.evaluation.bench import DEFAULT_PLANNERS, PLANNERS


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.closed_loop",
                                description="Corridor episodes per minute per planner.")
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--planners", default=",".join(DEFAULT_PLANNERS),
                   help="comma-separated, from " + ",".join(PLANNERS))
    p.add_argument("--episodes", type=int, nargs="+", default=[50, 4096],
                   help="batch sizes (episodes run as one batch)")
    p.add_argument("--repeats", type=int, default=1, help="timed calls per row after a first "
                   "call (compile + run); 0: compile ahead of time, then one timed call")
    p.add_argument("--seed", type=int, help="seed of the episodes (default 0)")
    p.add_argument("--stream", action="store_true", help="refill the batch: E slots draw "
                   "episodes from a pool of 6 E (shine_sim.stream) for --stream-steps control "
                   "periods; "
                   "the rate counts finished episodes")
    p.add_argument("--stream-steps", type=int, default=1200, help="control periods of a "
                   "--stream run (default: %(default)s = 60 s)")
    add_config_arguments(p)
    args = p.parse_args(argv)
    names = [n for n in args.planners.split(",") if n]
    bad = [n for n in names if n not in PLANNERS]
    if bad or not names:
        p.error(f"unknown planner(s) {','.join(bad) or '(none)'}; use {','.join(PLANNERS)}")
    if min(args.episodes) < 1 or args.repeats < 0 or args.stream_steps < 1:
        p.error("--episodes and --stream-steps must be positive, --repeats at least 0")
    args.planners = names
    return args


def _runner(args, config, planner, slots, scenarios, keys):
    """f(scenarios, keys) for one row, called once already (or compiled: --repeats 0)."""
    import jax

    from shine_sim import env, stream

    if args.stream:
        kw = {"slots": slots, "max_steps": args.stream_steps}
        if args.repeats == 0:
            return stream.compile_stream(planner, scenarios, config, keys=keys, **kw)
        run = lambda s, k: stream.run_stream(planner, s, config, keys=k, **kw)  # noqa: E731
    else:
        if args.repeats == 0:
            return env.compile_batch(planner, scenarios, config, keys)
        run = lambda s, k: env.run_batch(planner, s, config, keys=k)  # noqa: E731
    jax.block_until_ready(run(scenarios, keys))
    return run


def _outcomes(reached, collided) -> dict:
    """Success and collision rates of finished episodes (0 where there are none)."""
    n = max(reached.size, 1)
    return {"success_rate": float((reached & ~collided).sum() / n),
            "collision_rate": float(collided.sum() / n)}


def _batch_quality(traj, dt: float, guided: bool = False, config=None) -> tuple[dict, dict]:
    """(outcomes, motion means over successful episodes, passing fractions and, if guided, the
    guidance statistics; the per-episode metrics) of one batch."""
    from shine_sim.evaluation import metrics

    per_episode = metrics.batch_metrics(traj, dt, config or metrics.MetricsConfig())
    summary = metrics.summarize(per_episode)
    mean = summary["mean"]
    guidance = metrics.summarize_guidance(metrics.batch_guidance(traj)) if guided else None
    return ({"success_rate": mean["success_rate"], "collision_rate": mean["collision_rate"],
             **{k: mean[k] for k in ("avg_speed", "avg_acceleration", "avg_jerk")},
             "passing": summary["passing"], "n_encounters": summary["n_encounters"],
             "guidance": guidance},
            per_episode)


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax
    import numpy as np

    from shine_cli.config import shipped_base
    from shine_sim import env
    from shine_sim.evaluation import bench, metrics
    from shine_sim.scenarios import episode_keys

    tree = resolve(args, shipped_base(), values={"seed": args.seed})
    config, pcfg = tree.env, tree.planner
    out = {"date": date.today().isoformat(), "jax": jax.__version__,
           "python": platform.python_version(), "device": str(jax.devices()[0]),
           "device_kind": jax.devices()[0].device_kind, "plant": config.plant,
           "timeout_steps": config.timeout_steps, "mpc_schedule": pcfg.mpc.schedule,
           "backup_schedule": pcfg.backup_schedule, "stage_unroll": pcfg.mpc.stage_unroll,
           "outer_iterations": pcfg.mpc.outer_iterations, "on_failure": pcfg.mpc.on_failure,
           "keep_previous_path": pcfg.keep_previous_path,
           "mode": "stream" if args.stream else "batch", "config": config_dict(tree),
           "rows": []}
    episodes = {}  # "planner" (or "planner@E" with several sizes): per-episode metrics
    for name in args.planners:
        planner = bench.make_planner(name, pcfg, robot=tree.social_force_robot, drl=tree.drl)
        for n in args.episodes:
            pool = 6 * n if args.stream else n
            scenarios = env.make_scenarios(tree.scenario, tree.seed, pool, tree.pedestrians,
                                               layout=tree.layout)
            keys = jax.random.split(jax.random.fold_in(episode_keys(tree.seed, 1)[0], 1), pool)
            t0 = time.perf_counter()
            run = _runner(args, config, planner, n, scenarios, keys)
            first = time.perf_counter() - t0
            times = []
            for _ in range(max(args.repeats, 1)):
                t0 = time.perf_counter()
                result = jax.block_until_ready(run(scenarios, keys))
                times.append(time.perf_counter() - t0)
            sec = float(np.median(times))
            if args.stream:
                done = np.asarray(result.finished)
                finished, steps = int(done.sum()), int(result.steps)
                quality = _outcomes(np.asarray(result.reached_goal)[done],
                                    np.asarray(result.collided)[done])
            else:
                finished, steps = n, int(np.max(np.asarray(result.end_step)))
                quality, per_episode = _batch_quality(result, config.control_dt,
                                                     bench.uses_guidance(planner), tree.metrics)
                episodes[name if len(args.episodes) == 1 else f"{name}@{n}"] = per_episode
            row = {"planner": name, "episodes": n, "first_call_s": round(first, 2),
                   "run_s": round(sec, 3), "finished": finished,
                   "episodes_per_minute": round(60.0 * finished / sec, 1),
                   "ms_per_step": round(1e3 * sec / max(steps, 1), 2), **quality,
                   "steps_run": steps}
            success = quality["success_rate"]
            out["rows"].append(row)
            what = f"{n} slots, {finished} finished" if args.stream else f"x{n}"
            extra = "" if args.stream else (f"; jerk {row['avg_jerk']:.3f}; "
                                             f"behind {row['passing']['after']:.3f}")
            print(f"{name} {what}: {row['episodes_per_minute']:.0f} episodes/min "
                  f"({sec:.1f} s; first call {first:.1f} s; success {success:.2f}{extra}; "
                  f"{steps} steps)", flush=True)
            write_report(args.out, "closed_loop.json", out)  # keep partial results
            if episodes:
                metrics.episodes_csv(episodes, args.out / "episodes.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
