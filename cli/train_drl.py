"""`shine train-drl`: train the DRL baseline of Table II (SG-D3QN) in JAX (docs/drl.md).

    shine train-drl [--out FILE] [--quick] [--set KEY=VALUE] [--config FILE] [--print-config]

The policy's settings are the tree's `drl` section (shine_sim.baselines.drl.DRLConfig), the recipe
its `drl_train` section (shine_train.drl.DRLTrainConfig, the reference's budget by default);
--quick starts from DRLTrainConfig.smoke() (seconds on a CPU). Prints the evaluation curve,
then the checkpoint, the wall time, the gradient and environment steps.
"""

from __future__ import annotations

import argparse
import sys

from shine_jax import overrides

DEFAULT_OUT = "checkpoints/drl.msgpack"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register `train-drl` on the `shine` subparsers."""
    p = subparsers.add_parser(
        "train-drl", help="train the DRL baseline (SG-D3QN) on circle crossing",
        description="Train the DRL baseline of Table II (SG-D3QN: dueling double DQN over a "
        "graph-attention encoder, one-step lookahead with a learned human-motion predictor, "
        "RE3 exploration) on vmapped circle-crossing episodes with Social Force humans, the "
        "whole loop in JAX. Progress bar, periodic greedy evaluation, checkpoint (written "
        "atomically after each evaluation). `shine bench --planners drl --set "
        "drl.weights=FILE` runs it in the corridor.")
    p.add_argument("--out", metavar="FILE", default=DEFAULT_OUT,
                   help="checkpoint path (default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="a tiny smoke run (DRLTrainConfig.smoke(); --set on top)")
    overrides.add_arguments(p)
    p.set_defaults(func=run)
    return p


def base_tree(quick: bool = False):
    """The tree train-drl starts from: the offline base, with the smoke recipe for --quick."""
    import dataclasses

    from shine_cli import config
    from shine_train.drl import DRLTrainConfig

    base = config.offline_base()
    if quick:
        base = dataclasses.replace(base, drl_train=DRLTrainConfig.smoke())
    return base


def run(args: argparse.Namespace) -> int:
    import time

    from shine_cli import config
    from shine_train import drl as drl_train

    tree = config.resolve(args, base_tree(args.quick))
    t0 = time.time()
    _, meta = drl_train.train(tree.drl, tree.drl_train, out=args.out,
                              progress=sys.stderr.isatty())
    wall = time.time() - t0
    last = meta["history"][-1]
    print(f"saved {args.out}: evaluation success {last['success_rate']:.2f}, collision "
          f"{last['collision_rate']:.2f}, return {last['return']:.3f} on "
          f"{tree.drl_train.eval_episodes} episodes")
    print(f"wall time {wall:.1f} s on {meta['device']}: {meta['gradient_steps']} gradient "
          f"steps, {meta['env_steps']} environment steps, {meta['episodes']} episodes")
    return 0
