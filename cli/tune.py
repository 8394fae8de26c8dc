"""`shine tune`: planner parameters tuned by gradient through the closed loop (shine_lab.tune)."""

from __future__ import annotations

import argparse
import sys

from shine_cli import options
from shine_cli.options import positive_int
from shine_jax import overrides

#: `--quick`: a smoke run (tune and diff fields; --set applies on top).
QUICK = {"tune.steps": 2, "tune.episodes": 2, "tune.eval_episodes": 2, "diff.steps": 20,
         "diff.window": 10, "env.plant": "kinematic", "env.timeout_steps": 100}


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "tune", help="tune planner parameters by gradient through the closed loop",
        description="Optimise planner parameters (MPC cost weights, the consistency factor, "
        "the planning radius's allowance planner.pedestrian_margin, the speed limit "
        "planner.v_max; log space) with optax Adam on the differentiable "
        "closed loop (shine_lab.diff, kinematic plant, implicit MPC derivatives; "
        "diff.objective: 'surrogate' = soft collision margin, progress, jerk, |omega| over "
        "diff.steps control periods, or 'pareto' = soft collisions + diff.time_weight x soft "
        "time to goal, diff.steps=0 for whole episodes), on fresh "
        "training episodes each step; then a gradient-free (1+1)-ES at the same simulator cost; "
        "then the full closed loop (MJX plant) on held-out episodes before and after, paired "
        "by seed. Writes DIR/tune.json (replay the tuned values: shine bench --config "
        "DIR/tune.json) and DIR/tune.png. Settings: the tune and diff sections of the config "
        "tree (docs/differentiable.md).")
    options.add_differentiable_arguments(
        p, params_key="tune.params",
        params_default="mpc.weights,consistency,pedestrian_margin,v_max",
        quick_help="a tiny smoke run (2 steps of 2 episodes, 20-step episodes, the held-out "
        "loop on the kinematic plant and 5 s episodes; --set on top)", out_default="out/tune")
    p.add_argument("--episodes", type=positive_int, help="tune.episodes: training episodes per "
                   "step")
    p.add_argument("--steps", type=positive_int, help="tune.steps: optimiser steps")
    p.add_argument("--eval-episodes", type=positive_int, help="tune.eval_episodes: held-out "
                   "episodes")
    p.add_argument("--no-eval", action="store_true", help="skip the held-out closed loop")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from shine_cli import config
    from shine_lab import tune

    values = options.flag_values({
        "planner.kind": args.planner, "tune.params": args.params, "tune.episodes": args.episodes,
        "tune.steps": args.steps, "tune.eval_episodes": args.eval_episodes},
        QUICK if args.quick else None)
    tree = config.resolve(args, config.bench_base(), values=values)
    tune.check_params(tree.tune.params, tree.planner)  # bad names: one line, before any work
    tune.tune(tree, out=args.out, weights=args.weights, derived=config.DERIVED,
              progress=sys.stderr.isatty(), evaluate=not args.no_eval)
    return 0
