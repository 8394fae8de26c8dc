"""`shine branches`: counterfactual branches and the closed-loop Table I (shine_lab.branches)."""

from __future__ import annotations

import argparse
import sys

from shine_cli import options
from shine_cli.options import positive_int
from shine_jax import kinds, overrides

#: `--quick`: a smoke run (--set applies on top).
QUICK = {"episodes": 2, "branches.decisions": 2, "branches.horizon": 0.5}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "branches", help="what a class choice can buy: every class's continuation side by side",
        description="Runs episodes of a scenario with the planner `shine export` ships (as "
        "`shine bench` does), samples replans along them (branches.decisions, every "
        "branches.every s) and from each one forces every candidate class and rolls the whole "
        "loop (planner, reactive crowd, MJX plant) on for branches.horizon s. Per decision: the "
        "oracle class (no collision, then a minimum centre distance >= "
        "branches.clearance_target, then the most progress) and whether the classes' outcomes "
        "differ (a decision that matters); per selector (J_len, J_acc, J_mix, the H = 0 rule, "
        "fewest flips, random, the planner's learned cost, the planner as run) how often it "
        "picks the oracle class, with Wilson intervals. Writes DIR/branches.json (with the "
        "config tree), branches.md and branches.png (docs/branches.md).")
    p.add_argument("--scenario", help="scenario family (the tree's `scenario`; generated "
                   "families)")
    p.add_argument("--planner", choices=kinds.GUIDED, help="the guided planner whose "
                   "decisions are branched (planner.kind)")
    p.add_argument("--episodes", type=positive_int, help="episodes (the tree's `episodes`)")
    p.add_argument("--seed", type=int, help="seed (the tree's `seed`)")
    p.add_argument("--weights", help="a SHINE checkpoint instead of the shipped all-scene one")
    p.add_argument("--exact", action="store_true", help="exact observations instead of the "
                   "tracker model (as `shine bench --exact`)")
    p.add_argument("--oracle", action="store_true", help="also run the oracle planner (at every "
                   "replan the branches, then the oracle class; expensive) on the same episodes "
                   "against the planner's own: the headroom")
    p.add_argument("--quick", action="store_true", help="a tiny smoke run (2 episodes, 2 "
                   "decisions, 0.5 s branches; --set on top)")
    p.add_argument("--out", default="out/branches", help="output directory")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_lab import branch_report
    from shine_sim import registry

    values = options.flag_values({
        "scenario": args.scenario, "planner.kind": args.planner, "episodes": args.episodes,
        "seed": args.seed}, QUICK if args.quick else None)
    base = config.bench_base() if args.exact else config.shipped_base()
    tree = config.resolve(args, base, values=values)
    if registry.family(tree.scenario).source == "recordings":
        raise overrides.ConfigError(f"shine branches runs the generated families; "
                                    f"{tree.scenario!r} is built from recordings")
    if not kinds.guided(tree.planner.kind):
        raise overrides.ConfigError(f"shine branches needs a guided planner "
                                    f"({', '.join(kinds.GUIDED)}), got {tree.planner.kind!r}")
    branch_report.run(tree, out=args.out, weights=args.weights, progress=sys.stderr.isatty(),
                 oracle=args.oracle)
    return 0
