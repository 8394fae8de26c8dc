"""`shine train-drl`: train the DRL baseline of Table II (SG-D3QN) in JAX (docs/drl.md).

    shine train-drl [--out FILE] [--quick] [--set KEY=VALUE] [--config FILE] [--print-config]
    shine train-drl --seeds 0,1,2 --out DIR [--quick] ...

The policy's settings are the tree's `drl` section (shine_sim.baselines.drl.DRLConfig), the recipe
its `drl_train` section (shine_train.drl.DRLTrainConfig, the reference's budget by default);
--quick starts from DRLTrainConfig.smoke() (seconds on a CPU). Prints the evaluation curve,
then the checkpoint, the wall time, the gradient and environment steps. --seeds trains
several seeds at once as one vmapped program (shine_train.drl.train_seeds): --out is then a
directory that gets DIR/drl_seed{s}.msgpack per seed and DIR/drl_seeds_train.json.
"""

from __future__ import annotations

import argparse
import sys

from shine_jax import overrides

DEFAULT_OUT = "checkpoints/drl.msgpack"
DEFAULT_SEEDS_OUT = "checkpoints/drl_seeds"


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
    p.add_argument("--out", metavar="FILE", default=None,
                   help=f"checkpoint path (default: {DEFAULT_OUT}); with --seeds a directory "
                   f"(default: {DEFAULT_SEEDS_OUT})")
    p.add_argument("--seeds", metavar="LIST", help="comma-separated distinct seeds >= 0 "
                   "(e.g. 0,1,2), trained side by side in one program (about the cost of one "
                   "on a GPU): DIR/drl_seed{s}.msgpack each, DIR/drl_seeds_train.json; "
                   "drl_train.seed is then unused")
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


def parse_seeds(text: str) -> tuple[int, ...]:
    """--seeds: "0,1,2" -> (0, 1, 2); ValueError (one line) unless distinct integers >= 0."""
    from shine_train.drl import check_seeds

    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise ValueError(f"--seeds: expected comma-separated integers, got {text!r}")
    try:
        seeds = [int(t) for t in items]
    except ValueError:
        raise ValueError(f"--seeds: not an integer in {text!r}") from None
    try:
        return check_seeds(seeds)
    except ValueError as e:
        raise ValueError(f"--seeds: {e}") from None


def run(args: argparse.Namespace) -> int:
    import time

    from shine_cli import config
    from shine_train import drl as drl_train

    seeds = None
    if args.seeds is not None:
        try:
            seeds = parse_seeds(args.seeds)
        except ValueError as e:
            print(f"shine train-drl: error: {e}", file=sys.stderr)
            raise SystemExit(2) from None
    tree = config.resolve(args, base_tree(args.quick))
    t0 = time.time()
    if seeds is not None:
        return _run_seeds(args, tree, seeds, t0)
    out = args.out or DEFAULT_OUT
    _, meta = drl_train.train(tree.drl, tree.drl_train, out=out,
                              progress=sys.stderr.isatty())
    wall = time.time() - t0
    last = meta["history"][-1]
    print(f"saved {out}: evaluation success {last['success_rate']:.2f}, collision "
          f"{last['collision_rate']:.2f}, return {last['return']:.3f} on "
          f"{tree.drl_train.eval_episodes} episodes")
    print(f"wall time {wall:.1f} s on {meta['device']}: {meta['gradient_steps']} gradient "
          f"steps, {meta['env_steps']} environment steps, {meta['episodes']} episodes")
    return 0


def _run_seeds(args, tree, seeds, t0) -> int:
    import time
    from pathlib import Path

    from shine_sim import provenance
    from shine_train import drl as drl_train

    out = Path(args.out or DEFAULT_SEEDS_OUT)
    record = {"command": "shine " + " ".join(sys.argv[1:]) if sys.argv[1:] else "shine train-drl",
              "commit": provenance.commit(), "date": time.strftime("%Y-%m-%d", time.gmtime()),
              "config": overrides.to_dict(tree)}
    results = drl_train.train_seeds(tree.drl, tree.drl_train, seeds, out_dir=out,
                                    progress=sys.stderr.isatty(), record=record)
    wall = time.time() - t0
    for s, (_, meta) in zip(seeds, results, strict=True):
        last = meta["history"][-1]
        print(f"seed {s}: {drl_train.seed_checkpoint(out, s)}: evaluation success "
              f"{last['success_rate']:.2f}, collision {last['collision_rate']:.2f}, timeout "
              f"{last['timeout_rate']:.2f}, return {last['return']:.3f} on "
              f"{tree.drl_train.eval_episodes} episodes")
    meta = results[0][1]
    print(f"wall time {wall:.1f} s on {meta['device']} for {len(seeds)} seeds: "
          f"{meta['gradient_steps']} gradient steps, {meta['env_steps']} environment steps "
          f"(seed {seeds[0]}), {meta['episodes']} episodes each; wrote "
          f"{out / drl_train.SEEDS_FILE}")
    return 0
