"""`shine export` and `shine latency`: the robot's planner step, serialised or timed.

    shine export [--planner shine] [--out FILE] [--platforms cpu,cuda] [--random-weights]
    shine latency [--planner shine|gmpcc|lmpcc] [--repeats N] [--single-thread] [--out DIR]

Both resolve the config tree first (shine_cli.config.planner_base: the robot's Kalman
prediction and one-robot schedules; `--set planner.X=...` changes it) and build the planner from
the tree's PlannerConfig. Nothing heavy is imported at module level, so `shine --help` stays
instant and `--single-thread` can still reach XLA before jax starts (shine_jax.latency).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shine_cli.options import positive_int
from shine_jax import atomic, overrides
from shine_jax.latency import KINDS, limit_to_one_thread, measure, table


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
    parser.add_argument("--against", action="append", default=[], metavar="KEY=VALUE",
                        help="also time, in the same interleaved blocks, the in-process step "
                        "with this setting changed (an A/B on the same machine in the same "
                        "minutes; repeatable, like --set), e.g. planner.straight_wires=false")
    parser.set_defaults(func=run_latency)
    return parser


def planner_overrides(args: argparse.Namespace) -> dict:
    """build_planner keyword arguments of args.planner_config (the tree's PlannerConfig: every
    field but kind and network, which come from --planner and the checkpoint)."""
    return _overrides(args.planner_config)


def _overrides(config) -> dict:
    import dataclasses

    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
            if f.name not in ("kind", "network")}


def run_latency(args: argparse.Namespace) -> int:
    if args.single_thread:
        limit_to_one_thread()  # before jax: measure() imports it
    result = measure(args.planner, repeats=args.repeats, warmup=args.warmup,
                     single_thread=args.single_thread, device=args.device,
                     params="random" if args.random_weights else None,
                     config_overrides=planner_overrides(args),
                     against_overrides=(None if args.against_config is None
                                        else _overrides(args.against_config)),
                     against_label=", ".join(args.against))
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


def _planner_command(handler_name: str):
    """`shine export` / `shine latency`: resolve the tree (--planner is planner.kind), then
    the shine_cli.export handler with its planner config."""
    def handler(args: argparse.Namespace) -> int:
        import shine_cli.export as latency
        from shine_cli import config

        base, values = config.planner_base(args.planner), {"planner.kind": args.planner}
        tree = config.resolve(args, base, values=values)
        args.planner_config = tree.planner
        args.config_tree = config.config_dict(tree)
        args.against_config = None
        if getattr(args, "against", None):
            try:
                args.against_config = config.resolve_against(args, base, values=values).planner
            except overrides.ConfigError as e:
                print(f"shine latency: error: {e}", file=sys.stderr)
                return 2
        return getattr(latency, handler_name)(args)
    return handler


def add_parser(sub) -> None:
    """Add `shine export` and `shine latency` to the `shine` subparsers."""
    latency = sys.modules[__name__]

    exp = sub.add_parser(
        "export", help="serialise the planner step (weights included) for the robot",
        description="Export the jitted planner step (prediction, guidance, cost, selection, MPC) "
        "with jax.export, weights included, as one artifact that shine_jax.runtime.load runs "
        "with only jax imported (no flax, no mujoco). CPU, plus CUDA when a GPU is visible.")
    latency.add_export_arguments(exp)
    overrides.add_arguments(exp)
    exp.set_defaults(func=_planner_command("run_export"))

    lat = sub.add_parser(
        "latency", help="p50/p99 ms of the full planner step for one scene",
        description="Time the full planner step for one realistic scene (a dozen pedestrians) "
        "after compilation, in process and through the exported artifact; writes "
        "DIR/latency.json.")
    latency.add_latency_arguments(lat)
    overrides.add_arguments(lat)
    lat.set_defaults(func=_planner_command("run_latency"))
