"""The `shine` command line.

    shine data check [--data-dir D]          verify the ETH/UCY files (presence, SHA256, parsing)
    shine data fetch [--dest D] [--url-base URL]   download and verify them
    shine train --test-scene SCENE | --all [--candidates ours|reference]
                                              train the SHINE network (clean leave-one-out)
    shine evaluate-prediction [--scenes ...] [--candidates ours|reference]
                                              Table I: accuracy of every cost per scene
    shine bench [--scenario S] [--episodes E] [--planners LIST]   Tables II and III
    shine export | latency [--planner KIND]      the robot's planner step
    shine attack [--planner shine] [--episodes E] [--steps N] [--out DIR]
                                              crowds that make the planner collide
    shine branches | finetune [--scenario S]     counterfactual class choices; the cost
                                              trained on their outcomes
    shine train-drl | tune | sensitivity          the DRL baseline; differentiable experiments

One module per command or group: data, train (train, evaluate-prediction), bench, export
(export, latency), train_drl, tune, sensitivity, attack, branches, finetune; each has
add_parser(sub).

Every command that runs the planner, the simulator or training takes the same config options
(shine_cli.config; docs/config.md): --set KEY=VALUE (dotted keys into the one config tree,
repeatable), --config FILE (JSON or TOML, a partial tree or a result file with the tree under
"config") and --print-config; a bad key or value is one line naming the nearest keys, exit 2.

User errors print one line `shine: error: ...` to stderr and exit non-zero, without a traceback.
Heavy imports (jax, the planner) happen inside the subcommands, so `--help` is instant.
Every command but `shine data` keeps compiled programs in the persistent cache
(shine_cli.compile_cache; SHINE_COMPILE_CACHE=off turns it off).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from shine_jax.errors import ShineError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shine",
        description="SHINE social navigation in JAX: data, training, evaluation, benchmarks.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    from shine_cli import (
        attack,
        bench,
        branches,
        data,
        export,
        finetune,
        sensitivity,
        train,
        train_drl,
        tune,
    )

    for command in (data, train, bench, export, train_drl, tune, sensitivity, attack, branches,
                    finetune):
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "data":
        from shine_cli import compile_cache

        compile_cache.enable()
    try:
        return int(args.func(args) or 0)
    except (ShineError, ValueError) as e:
        print(f"shine: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("shine: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
