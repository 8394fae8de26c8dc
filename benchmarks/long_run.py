"""Long closed-loop runs: millions of control steps without a non-finite value, a runaway command
or growing memory.

    python -m benchmarks.long_run --out out/long_run --planner shine --steps 1000000
    [--set env.plant=kinematic] [--config FILE] [--print-config]

The corridor runs as refilled windows (`shine_sim.stream`): S slots, each window `--window`
control periods long, every window a fresh pool of 4 S seeded episodes (seed + window), the same
compiled program for every window. Every slot simulates one control step of some episode per
period, so a window simulates S x window steps; windows repeat until `--steps` are done. Each
episode records whether every command, robot state and pedestrian state it went through was
finite, and its largest |v| and |omega| commands (StreamResult). Per window the report keeps the
episodes finished, their outcomes, the non-finite episodes, the largest commands against the
planner's limits, the process's resident memory (VmRSS) and, on a GPU, the device's bytes in use,
so that flat memory is measured, not assumed. Writes DIR/long_run.json and DIR/long_run.png.
"""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

from shine_cli.config import add_config_arguments
from shine_jax.kinds import KINDS


def resident_mb() -> float:
    """This process's resident memory (VmRSS) in MiB; NaN where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def device_mb() -> float | None:
    """Bytes in use on the default device in MiB (None where the backend does not say)."""
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return stats["bytes_in_use"] / 2**20 if "bytes_in_use" in stats else None


def command_limits(planner) -> tuple[float, float] | None:
    """(largest |v| m/s, largest |omega| rad/s) a planner may command, from its MPC config; None
    for planners without one (the Social Force robot caps its own commands)."""
    cfg = getattr(getattr(planner, "config", None), "mpc", None)
    if cfg is None:
        return None
    return max(abs(cfg.v_min), abs(cfg.v_max)), cfg.w_max


def run(tree, *, planner_name: str, steps: int, slots: int, window: int, seed: int,
        weights: str | None = None, progress: bool = True) -> dict:
    """Windows of the refilled corridor until `steps` control steps are simulated, for the
    resolved config tree (shine_cli.config.Config); the report."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from shine_cli.config import config_dict
    from shine_sim import env, stream
    from shine_sim.evaluation import bench

    planner = bench.make_planner(planner_name, tree.planner, weights=weights,
                                 robot=tree.social_force_robot)
    config = tree.env
    plant = config.plant
    limits = command_limits(planner)
    pool_size = 4 * slots
    windows = max(1, -(-steps // (slots * window)))
    rows, t0 = [], time.perf_counter()
    bar = tqdm(range(windows), desc=f"{planner_name}: windows of {slots} x {window}",
               disable=not progress)
    for w in bar:
        pool = env.make_scenarios("corridor", seed + w, pool_size, n_peds=tree.pedestrians,
                                  layout=tree.layout)
        start = time.perf_counter()
        result = jax.block_until_ready(stream.run_stream(planner, pool, config, slots=slots,
                                                         max_steps=window))
        seconds = time.perf_counter() - start
        r = {f: np.asarray(getattr(result, f)) for f in (
            "started", "finished", "reached_goal", "collided", "timed_out", "finite",
            "max_speed", "max_turn_rate")}
        done = r["finished"]
        started = r["started"]
        row = {
            "window": w, "seed": seed + w, "steps": int(result.steps),
            "control_steps": slots * int(result.steps), "seconds": seconds,
            "pool_exhausted": bool(started.all()),
            "episodes_finished": int(done.sum()),
            "success": int((done & r["reached_goal"]).sum()),
            "collisions": int((done & r["collided"]).sum()),
            "timeouts": int((done & r["timed_out"]).sum()),
            # Unfinished episodes count too: their flags cover the steps they ran.
            "non_finite_episodes": int((started & ~r["finite"]).sum()),
            "max_speed": float(r["max_speed"][started].max(initial=0.0)),
            "max_turn_rate": float(r["max_turn_rate"][started].max(initial=0.0)),
            "resident_mb": resident_mb(), "device_mb": device_mb(),
        }
        rows.append(row)
        bar.set_postfix(nonfinite=sum(x["non_finite_episodes"] for x in rows),
                        rss=f"{row['resident_mb']:.0f}MiB")
    total = sum(x["control_steps"] for x in rows)
    later = rows[1:] or rows  # the first window includes compilation
    rss = [x["resident_mb"] for x in later]
    dev = [x["device_mb"] for x in later if x["device_mb"] is not None]
    over = (None if limits is None else
            sum(x["max_speed"] > limits[0] + 1e-5 or x["max_turn_rate"] > limits[1] + 1e-5
                for x in rows))
    return {
        "planner": planner_name, "plant": plant, "slots": slots, "window": window,
        "windows": windows, "control_steps": total, "seed": seed,
        "device": str(jax.devices()[0]), "jax": jax.__version__,
        "seconds": time.perf_counter() - t0,
        "steps_per_second_after_first": (sum(x["control_steps"] for x in later)
                                         / max(sum(x["seconds"] for x in later), 1e-9)),
        "episodes_finished": sum(x["episodes_finished"] for x in rows),
        "success_rate": (sum(x["success"] for x in rows)
                         / max(sum(x["episodes_finished"] for x in rows), 1)),
        "non_finite_episodes": sum(x["non_finite_episodes"] for x in rows),
        "command_limits": limits, "windows_over_limits": over,
        "pool_exhausted_windows": sum(x["pool_exhausted"] for x in rows),
        "resident_mb_growth_after_first": (max(rss) - rss[0]) if rss else None,
        "device_mb_growth_after_first": (max(dev) - dev[0]) if dev else None,
        "rows": rows, "config": config_dict(tree),
    }


def plot(report: dict, path: Path) -> None:
    """Resident (and device) memory and throughput per window."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shine_jax.atomic import write_bytes

    rows = report["rows"]
    w = [r["window"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    a.plot(w, [r["resident_mb"] for r in rows], "o-", label="host resident")
    if any(r["device_mb"] is not None for r in rows):
        a.plot(w, [r["device_mb"] or 0.0 for r in rows], "s-", label="device in use")
    a.set(xlabel="window", ylabel="MiB", title="memory per window")
    a.legend()
    b.plot(w, [r["control_steps"] / r["seconds"] for r in rows], "o-")
    b.set(xlabel="window", ylabel="control steps / s",
          title=f"{report['planner']}: {report['control_steps']:,} steps")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.long_run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output directory (created)")
    p.add_argument("--planner", default="shine",
                   help="social_force, lmpcc, gmpcc or shine (default: shine)")
    p.add_argument("--steps", type=int, default=1_000_000,
                   help="control steps to simulate in all (default: 10^6)")
    p.add_argument("--slots", type=int, default=256, help="episodes side by side (default 256)")
    p.add_argument("--window", type=int, default=600,
                   help="control periods per window (default 600 = 30 s)")
    p.add_argument("--seed", type=int, default=0, help="window w uses seed + w (default 0)")
    p.add_argument("--weights", help="SHINE checkpoint (default: the shipped all-scene model)")
    add_config_arguments(p)
    args = p.parse_args(argv)
    if min(args.steps, args.slots, args.window) < 1:
        p.error("--steps, --slots and --window must be positive")
    if args.planner not in ("social_force", *KINDS):
        p.error(f"unknown planner {args.planner!r}; use social_force, lmpcc, gmpcc or shine")
    from benchmarks.common import write_report
    from shine_cli.config import resolve, shipped_base

    tree = resolve(args, shipped_base(), values={"seed": args.seed})
    report = run(tree, planner_name=args.planner, steps=args.steps, slots=args.slots,
                 window=args.window, seed=args.seed, weights=args.weights)
    write_report(args.out, "long_run.json", report)
    plot(report, args.out / "long_run.png")
    print(f"{report['planner']}: {report['control_steps']:,} control steps in "
          f"{report['seconds']:.0f} s, {report['non_finite_episodes']} non-finite episodes, "
          f"windows over the command limits: {report['windows_over_limits']}, resident memory "
          f"growth after the first window {report['resident_mb_growth_after_first']:.1f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
