"""`shine bench`: the closed-loop benchmark, Tables II and III."""

from __future__ import annotations

import argparse
import sys

from shine_cli.options import positive_int as _positive_int
from shine_jax import overrides
from shine_sim import registry
from shine_sim.evaluation.bench import DEFAULT_CHUNK


def _planner_list(text: str) -> list[str]:
    PLANNERS = registry.PLANNERS
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in PLANNERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown planner(s) {', '.join(bad) or text!r}; "
                                         f"choose from {','.join(PLANNERS)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"planner listed twice in {text!r}")
    return names


def _bench(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_jax import sharding
    from shine_sim.evaluation import bench

    if args.distributed:  # before anything starts a jax backend
        sharding.initialize_distributed()
    base = config.bench_base() if args.exact else config.shipped_base()
    tree = config.resolve(args, base, values={
        "scenario": args.scenario, "episodes": args.episodes, "seed": args.seed})
    replay = None
    if args.scenarios:
        from shine_lab import attack

        replay = (args.scenarios, attack.load_failures(args.scenarios),
                  attack.load_failure_keys(args.scenarios))
    elif tree.scenario == "replay":
        import dataclasses

        from shine_train import replay_scenarios

        episodes = replay_scenarios.sample(replay_scenarios.SCENES, tree.episodes, tree.seed,
                                           config=tree.replay)
        scenarios = replay_scenarios.to_scenarios(episodes)
        steps = int(scenarios.recorded.present.shape[-1]) - 1
        if tree.env.timeout_steps < steps:  # the episodes' own deadlines end them earlier
            tree = dataclasses.replace(tree, env=dataclasses.replace(tree.env,
                                                                     timeout_steps=steps))
        counts = {s: int(sum(1 for x in episodes.scene if x == s))
                  for s in replay_scenarios.SCENES}
        per_scene = ", ".join(f"{s} {n}" for s, n in counts.items())
        passed = sum(c["accepted"] for c in episodes.screen.values())
        print(f"replay: {len(episodes)} episodes ({per_scene}) of {passed} that pass the screen",
              file=sys.stderr)
        replay = ("ETH/UCY replays", scenarios, None)
    bench.run(tree, planners=args.planners, out=args.out, chunk=args.chunk,
              devices=args.devices, weights=args.weights, progress=sys.stderr.isatty(),
              replay=replay)
    return 0


def add_parser(sub) -> None:
    """Add this module's subcommands to the `shine` subparsers."""
    be = sub.add_parser(
        "bench", help="closed-loop benchmark: Tables II and III (the main job)",
        description="Run every planner on the same seeded episodes of a scenario, all episodes "
        "of a planner as one batched JAX program (planner + MJX Jackal + Social Force crowd, "
        "lax.scan over time, vmap over episodes). Prints Tables II and III beside the paper's "
        "and writes DIR/metrics.json, metrics.csv, tables.md and figures (trajectories, metric "
        "bars, guidance classes).")
    be.add_argument("--scenario", choices=list(registry.SCENARIOS), help="scenario family: "
                    + "; ".join(f"{f.name}: {f.help}" for f in registry.SCENARIOS.values())
                    + " (the tree's scenario)")
    be.add_argument("--episodes", type=_positive_int,
                    help="episodes per planner (the tree's episodes)")
    be.add_argument("--seed", type=int, help="seed: episode e of seed s is fully determined "
                    "(the tree's seed)")
    be.add_argument("--planners", type=_planner_list, default=",".join(registry.PLANNERS),
                    metavar="LIST", help="comma-separated planners (default: %(default)s)")
    be.add_argument("--out", metavar="DIR", default="out/bench", help="output directory "
                    "(default: %(default)s)")
    be.add_argument("--chunk", type=_positive_int, metavar="E", help="episodes per compiled "
                    f"batch (default: min(episodes, {DEFAULT_CHUNK['cpu']}) on the CPU, "
                    f"min(episodes, {DEFAULT_CHUNK['gpu']} per device) on GPUs)")
    be.add_argument("--devices", type=_positive_int, metavar="N", help="split episodes over "
                    "the first N local devices (default: one device)")
    be.add_argument("--distributed", action="store_true", help="multi-host: call "
                    "jax.distributed.initialize() first; --devices then counts all hosts' devices")
    be.add_argument("--weights", metavar="FILE", help="SHINE checkpoint (default: the shipped "
                    "all-scene model)")
    be.add_argument("--exact", action="store_true", help="exact observations: every "
                    "pedestrian's true position and velocity, constant-velocity prediction "
                    "(default: what `shine export` ships, the Kalman filter on the tracker "
                    "model's noisy slots; env.perception, env.tracker.*)")
    be.add_argument("--scenarios", metavar="FILE", help="replay the episodes of a failures "
                    "file (shine attack's failures.npz) with their planner keys, instead of "
                    "--scenario/--episodes/--seed")
    overrides.add_arguments(be)
    be.set_defaults(func=_bench)
