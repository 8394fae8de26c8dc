"""`shine sensitivity`: elasticities of the closed loop's outcomes (shine_lab.sensitivity)."""

from __future__ import annotations

import argparse

from shine_cli import options
from shine_cli.options import positive_int
from shine_jax import overrides

#: `--quick`: a smoke run (--set applies on top).
QUICK = {"episodes": 2, "diff.steps": 20}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "sensitivity", help="elasticities of margin, jerk and time to goal to parameters",
        description="For each parameter (MPC cost weights, the consistency factor, Social "
        "Force crowd parameters), the elasticity (p / J) dJ/dp of the soft collision margin, "
        "the jerk and the time to goal of the differentiable closed loop (shine_lab.diff; "
        "episodes of the scenario and seed), by forward mode, each checked against central "
        "differences on the same episodes and flagged non-smooth where they disagree. Writes "
        "DIR/sensitivity.json and DIR/sensitivity.png (docs/differentiable.md).")
    options.add_differentiable_arguments(
        p, params_key="sensitivity.params",
        params_default="mpc.weights,consistency,crowd.strength,crowd.range",
        quick_help="a tiny smoke run (2 episodes of 20 steps; --set on top)",
        out_default="out/sensitivity")
    p.add_argument("--episodes", type=positive_int, help="episodes (the tree's episodes)")
    p.add_argument("--seed", type=int, help="seed (the tree's seed)")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_lab import diff, sensitivity

    values = options.flag_values({
        "planner.kind": args.planner, "sensitivity.params": args.params,
        "episodes": args.episodes, "seed": args.seed}, QUICK if args.quick else None)
    tree = config.resolve(args, config.bench_base(), values=values)
    diff.resolve_names(tree.sensitivity.params, tree.planner)  # bad names: one line, first
    sensitivity.sensitivity(tree, out=args.out, weights=args.weights)
    return 0
