"""Latency of the full planner step, in process and through the exported artifact; the CLI glue
of `shine latency` and `shine export`.

    shine latency [--planner shine|gmpcc|lmpcc] [--repeats N] [--single-thread] [--out DIR]
    shine export [--planner shine] [--out FILE] [--platforms cpu,cuda] [--random-weights]

Nothing heavy is imported at module level (argparse only), so registering these subcommands
keeps `shine --help` instant and `--single-thread` can still reach XLA: its XLA_FLAGS
("--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1", one CPU thread) only take
effect when set before jax first initialises a backend, i.e. before the first array or device
query of the process. `measure(single_thread=True)` sets them and reports in
result["single_thread"] whether that was still possible.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shine_jax import atomic
from shine_jax.errors import ShineError

SINGLE_THREAD_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
KINDS = ("shine", "gmpcc", "lmpcc")


def _backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # a private API: assume the worst
        return True


def limit_to_one_thread() -> bool:
    """Add the one-thread XLA_FLAGS; True if they are in force.

    They are when added before jax started its backend, or when they were already set when
    this module was imported. After the backend started, setting them changes nothing.
    """
    global _in_force
    if not _backend_started():
        flags = os.environ.get("XLA_FLAGS", "")
        if SINGLE_THREAD_FLAGS not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREAD_FLAGS}".strip()
        _in_force = True
    return _in_force


_in_force = SINGLE_THREAD_FLAGS in os.environ.get("XLA_FLAGS", "") and not _backend_started()


def _stats(seconds: Sequence[float]) -> dict[str, float]:
    import numpy as np

    ms = np.asarray(seconds) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "min_ms": float(ms.min()), "max_ms": float(ms.max())}


def _time(fn, args, repeats: int, warmup: int) -> list[float]:
    import jax

    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out.append(time.perf_counter() - t)
    return out


def measure(kind: str = "shine", *, repeats: int = 200, warmup: int = 5,
            single_thread: bool = False, device: str | None = None, params: Any = None,
            n_pedestrians: int = 12, config_overrides: dict | None = None) -> dict:
    """Latency of one full step (ms) on the example scene (export.example_inputs), after
    compilation, in process (jax.jit) and through an exported artifact loaded by the runtime.

    The same inputs every repeat (one scene); the exported path includes the runtime's input
    checks. params: as export.build_planner (None: the shipped weights for shine, random with a
    note while they are missing; the timing does not depend on the values). device: "cpu",
    "gpu" or None (jax's default). Returns {"planner", "device", "device_kind",
    "single_thread", "repeats", "warmup", "pedestrians", "weights", "jax_version",
    "in_process": {"compile_s", "p50_ms", "p99_ms", "mean_ms", "min_ms", "max_ms"},
    "exported": {"export_s", "compile_s", ...the same}}.
    """
    if kind not in KINDS:
        raise ShineError(f"unknown planner kind {kind!r}; expected one of {', '.join(KINDS)}")
    if repeats < 1 or warmup < 0:
        raise ShineError(f"need repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    threaded = limit_to_one_thread() if single_thread else False
    import jax

    from shine_jax import checkpoint, export, runtime

    weights = None
    if kind == "shine":
        weights = "given" if params is not None else "shipped all"
        if params is None and not checkpoint.shipped_path("all").is_file():
            params, weights = "random", "random (shipped weights missing)"
        elif isinstance(params, str) and params == "random":
            weights = "random"
    planner = export.build_planner(kind, params=params, **(config_overrides or {}))
    dev = runtime._resolve_device(device)
    with jax.default_device(dev):
        obs0 = export.blank_observation(n_pedestrians)
        state0 = planner.init(obs0)
        t = time.perf_counter()
        compiled = jax.jit(planner.step).lower(state0, obs0).compile()
        compile_s = time.perf_counter() - t
        state, obs = export.example_inputs(seed=0, planner=planner, n_pedestrians=n_pedestrians,
                                           step=compiled)
        state, obs = jax.device_put((state, obs), dev)
        in_process = {"compile_s": compile_s, **_stats(_time(compiled, (state, obs), repeats,
                                                               warmup))}
        platform = "cpu" if dev.platform == "cpu" else "cuda"
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            path = export.write_artifact(Path(tmp) / "step.shine", planner, example_state=state,
                                         example_observation=obs, platforms=(platform,))
            export_s = time.perf_counter() - t
            step = runtime.load(path, device=dev)
        flat = runtime.flatten_inputs(state, obs)
        t = time.perf_counter()
        jax.block_until_ready(step(*flat))
        exported = {"export_s": export_s, "compile_s": time.perf_counter() - t,
                    **_stats(_time(step, flat, repeats, warmup))}
    return {"planner": kind, "device": dev.platform, "device_kind": dev.device_kind,
            "single_thread": bool(threaded), "repeats": repeats, "warmup": warmup,
            "pedestrians": n_pedestrians, "weights": weights, "jax_version": jax.__version__,
            "in_process": in_process, "exported": exported}


def table(result: dict) -> str:
    """A small text table of a measure() result."""
    lines = [f"{result['planner']} step on {result['device_kind']} ({result['pedestrians']} "
             f"pedestrians, {result['repeats']} repeats"
             f"{', one thread' if result['single_thread'] else ''})",
             f"{'path':<12}{'compile s':>10}{'p50 ms':>9}{'p99 ms':>9}{'mean ms':>9}"]
    for name in ("in_process", "exported"):
        r = result[name]
        lines.append(f"{name.replace('_', '-'):<12}{r['compile_s']:>10.1f}{r['p50_ms']:>9.2f}"
                     f"{r['p99_ms']:>9.2f}{r['mean_ms']:>9.2f}")
    return "\n".join(lines)


# -- argparse ------------------------------------------------------------------------------------


def positive_int(text: str) -> int:
    """argparse type: an integer > 0 (shared by the shine subcommands)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def add_latency_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of `shine latency`; run_latency is the handler."""
    parser.description = ("Time one full planner step (prediction, guidance, cost, MPC) on a "
                          "12-pedestrian scene after compilation, in process and through the "
                          "exported artifact; print a table and write DIR/latency.json.")
    parser.add_argument("--planner", choices=KINDS, default="shine",
                        help="planner kind (default: %(default)s)")
    parser.add_argument("--repeats", type=positive_int, default=200, metavar="N",
                        help="timed steps (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=5, metavar="N",
                        help="untimed steps after compilation (default: %(default)s)")
    parser.add_argument("--single-thread", action="store_true",
                        help="one XLA CPU thread (takes effect only before jax starts)")
    parser.add_argument("--device", choices=("cpu", "gpu"), help="device (default: jax's)")
    parser.add_argument("--random-weights", action="store_true", help="random SHINE weights "
                        "(default: shipped, random when missing)")
    parser.add_argument("--out", metavar="DIR", default="out/latency",
                        help="output directory (default: %(default)s)")
    parser.set_defaults(func=run_latency)
    return parser


def planner_overrides(args: argparse.Namespace) -> dict:
    """build_planner keyword arguments of args.planner_config (a PlannerConfig set by the
    `shine` command: every field but kind and network, which come from --planner and the
    checkpoint); without one, the robot's defaults (Kalman prediction)."""
    import dataclasses

    config = getattr(args, "planner_config", None)
    if config is None:
        return {"prediction": "kalman"}
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
            if f.name not in ("kind", "network")}


def run_latency(args: argparse.Namespace) -> int:
    if args.single_thread:
        limit_to_one_thread()  # before jax: measure() imports it
    given = getattr(args, "planner_config", None) is not None  # from `shine latency`
    result = measure(args.planner, repeats=args.repeats, warmup=args.warmup,
                     single_thread=args.single_thread, device=args.device,
                     params="random" if args.random_weights else None,
                     **({"config_overrides": planner_overrides(args)} if given else {}))
    if getattr(args, "config_tree", None) is not None:
        result["config"] = args.config_tree
    if args.single_thread and not result["single_thread"]:
        print("shine: warning: jax had started; --single-thread had no effect", file=sys.stderr)
    path = atomic.write_text(Path(args.out) / "latency.json", json.dumps(result, indent=2) + "\n")
    print(table(result))
    if result["weights"] and result["weights"].startswith("random"):
        print(f"weights: {result['weights']}")
    print(f"wrote {path}")
    return 0


def _platform_list(text: str) -> list[str]:
    names = [p.strip().lower() for p in text.split(",") if p.strip()]
    known = ("cpu", "cuda", "rocm", "tpu")
    bad = [p for p in names if p not in known]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown platform(s) {', '.join(bad) or text!r}; "
                                         f"choose from {','.join(known)}")
    return names


def add_export_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of `shine export`; run_export is the handler."""
    parser.description = ("Export the planner step (weights included) as one compiled artifact "
                          "that shine_jax.runtime loads with jax alone (no flax, no planner "
                          "code). Written atomically.")
    parser.add_argument("--planner", choices=KINDS, default="shine",
                        help="planner kind (default: %(default)s)")
    parser.add_argument("--out", metavar="FILE", help="artifact path (default: "
                        "out/PLANNER.step)")
    parser.add_argument("--platforms", type=_platform_list, metavar="LIST",
                        help="comma-separated, e.g. cpu,cuda (default: cpu, plus cuda when a "
                        "GPU is visible)")
    weights = parser.add_mutually_exclusive_group()
    weights.add_argument("--random-weights", action="store_true", help="random network weights "
                         "(a demo; default: the shipped 'all' checkpoint)")
    weights.add_argument("--checkpoint", metavar="FILE", help="network checkpoint to embed")
    parser.add_argument("--pedestrians", type=positive_int, default=12, metavar="P",
                        help="pedestrian slots, fixed in the artifact (default: %(default)s)")
    parser.set_defaults(func=run_export)
    return parser


def run_export(args: argparse.Namespace) -> int:
    from shine_jax import checkpoint, export

    params = "random" if args.random_weights else args.checkpoint
    weights = None
    if args.planner == "shine":
        weights = ("random" if args.random_weights else args.checkpoint
                   or f"shipped all ({checkpoint.shipped_path('all').name})")
    planner = export.build_planner(args.planner, params=params, **planner_overrides(args))
    obs = export.blank_observation(args.pedestrians)
    out = Path(args.out or f"out/{args.planner}.step")
    path = export.write_artifact(out, planner, example_state=planner.init(obs),
                                 example_observation=obs, platforms=args.platforms,
                                 meta={"weights": weights})
    from shine_jax import runtime

    head = runtime.read_header(path)
    size = path.stat().st_size
    print(f"wrote {path} ({size / 1e6:.2f} MB): {args.planner} planner, "
          f"{args.pedestrians} pedestrian slots, platforms {','.join(head['platforms'])}, "
          f"weights {weights or 'none'}")
    return 0


def _main(add, argv: Sequence[str] | None, prog: str) -> int:
    parser = add(argparse.ArgumentParser(prog=prog))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ShineError, ValueError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    """`shine latency` on its own (python -m shine_jax.latency)."""
    return _main(add_latency_arguments, argv, "shine latency")


def export_main(argv: Sequence[str] | None = None) -> int:
    """`shine export` on its own."""
    return _main(add_export_arguments, argv, "shine export")


if __name__ == "__main__":
    sys.exit(main())
