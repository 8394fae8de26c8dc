"""`shine sensitivity`: elasticities of the closed loop's outcomes (shine_sim.sensitivity)."""

from __future__ import annotations

import argparse

from shine_jax import overrides
from shine_jax.latency import positive_int

#: `--quick`: a smoke run (--set applies on top).
QUICK = {"episodes": 2, "diff.steps": 20, "diff.window": 10}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "sensitivity", help="elasticities of margin, jerk and time to goal to parameters",
        description="For each parameter (MPC cost weights, the consistency factor, Social "
        "Force crowd parameters), the elasticity (p / J) dJ/dp of the soft collision margin, "
        "the jerk and the time to goal of the differentiable closed loop (shine_sim.diff; "
        "episodes of the scenario and seed), by forward mode, each checked against central "
        "differences on the same episodes and flagged non-smooth where they disagree. Writes "
        "DIR/sensitivity.json and DIR/sensitivity.png (docs/differentiable.md).")
    p.add_argument("--planner", choices=("lmpcc", "gmpcc", "shine"), default="shine",
                   help="planner.kind (default: %(default)s)")
    p.add_argument("--params", metavar="LIST", help="sensitivity.params (default: "
                   "mpc.weights,consistency,crowd.strength,crowd.range)")
    p.add_argument("--episodes", type=positive_int, help="episodes (default: 50)")
    p.add_argument("--seed", type=int, help="seed (default: 0)")
    p.add_argument("--weights", metavar="FILE", help="SHINE checkpoint (default: the shipped "
                   "all-scene model)")
    p.add_argument("--quick", action="store_true", help="a tiny smoke run (2 episodes of 20 "
                   "steps; --set on top)")
    p.add_argument("--out", metavar="DIR", default="out/sensitivity", help="output directory "
                   "(default: %(default)s)")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_sim import diff, sensitivity

    values = dict(QUICK) if args.quick else {}
    given = {"planner.kind": args.planner, "sensitivity.params": args.params,
             "episodes": args.episodes, "seed": args.seed}
    values.update({k: v for k, v in given.items() if v is not None})
    tree = config.resolve(args, config.bench_base(), values=values)
    diff.resolve_names(tree.sensitivity.params, tree.planner)  # bad names: one line, first
    sensitivity.sensitivity(tree, out=args.out, weights=args.weights)
    return 0
