"""Command-line options more than one command shares, without heavy imports (so `--help`
stays instant): the block of the differentiable commands and the flag-to-key mapping."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any


def add_differentiable_arguments(parser: argparse.ArgumentParser, *, params_key: str,
                                  params_default: str, quick_help: str, out_default: str
                                  ) -> None:
    """The options `shine tune` and `shine sensitivity` share: --planner (planner.kind),
    --params (params_key), --weights, --quick, --out."""
    parser.add_argument("--planner", choices=("lmpcc", "gmpcc", "shine"), default="shine",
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
