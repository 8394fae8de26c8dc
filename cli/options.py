"""Command-line options more than one command shares, without heavy imports (so `--help`
stays instant): the block of the differentiable commands, the flag-to-key mapping and the
positive-integer type."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from shine_jax.kinds import KINDS


def add_differentiable_arguments(parser: argparse.ArgumentParser, *, params_key: str,
                                  params_default: str, quick_help: str, out_default: str
                                  ) -> None:
    """The options `shine tune` and `shine sensitivity` share: --planner (planner.kind),
    --params (params_key), --weights, --quick, --out."""
    parser.add_argument("--planner", choices=KINDS, default="shine",
                        help="planner.kind (default: %(default)s)")
    parser.add_argument("--params", metavar="LIST", help=f"{params_key}: comma-separated "
                        "parameters (mpc.weights = every MPC cost weight, or single ones: "
                        f"mpc.w_a, mpc.w_omega, ...; consistency; default: {params_default}; "
                        "docs/differentiable.md lists them)")
    parser.add_argument("--weights", metavar="FILE", help="SHINE checkpoint (default: the "
                        "shipped all-scene model)")
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out", metavar="DIR", default=out_default, help="output directory "
                        "(default: %(default)s)")


def flag_values(given: Mapping[str, Any], quick: Mapping[str, Any] | None = None
                ) -> dict[str, Any]:
    """{dotted key: value} for resolve(): the `--quick` preset (when given), then the flags
    given (None entries, i.e. flags not given, skipped)."""
    values = dict(quick or {})
    values.update({k: v for k, v in given.items() if v is not None})
    return values


def positive_int(text: str) -> int:
    """argparse type: an integer > 0 (shared by the shine subcommands)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value
