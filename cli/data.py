"""`shine data check` and `shine data fetch`: the ETH/UCY files."""

from __future__ import annotations

import argparse
import sys


def _data_check(args: argparse.Namespace) -> int:
    from shine_train import eth_ucy

    root = eth_ucy.resolve_data_dir(args.data_dir)
    problems, counts = eth_ucy.check(root)
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        print(f"shine: error: {len(problems)} problem(s) in {root}", file=sys.stderr)
        return 1
    summary = eth_ucy.scene_summary(root)
    print(f"{root}: all {len(counts)} files present, checksums match, "
          f"{sum(counts.values())} rows parse")
    print(f"{'scene':<8}{'rows':>8}{'frames':>8}{'tracks':>8}{'seconds':>9}")
    for scene, s in summary.items():
        print(f"{scene:<8}{s['rows']:>8}{s['frames']:>8}{s['tracks']:>8}{s['seconds']:>9.1f}")
    return 0


def _data_fetch(args: argparse.Namespace) -> int:
    from shine_train import eth_ucy, fetch

    dest = eth_ucy.resolve_data_dir(args.dest)
    status = fetch.fetch(dest, args.url_base, timeout=args.timeout,
                         show_progress=sys.stderr.isatty())
    kept = sum(v == "kept" for v in status.values())
    print(f"{dest}: {len(status) - kept} downloaded, {kept} already present; all verified")
    return 0




def add_parser(sub) -> None:
    """Add this module's subcommands to the `shine` subparsers."""
    from shine_train.fetch import DEFAULT_URL_BASE

    data = sub.add_parser("data", help="ETH/UCY data: check or fetch",
                          description="Manage the ETH/UCY pedestrian data (never shipped with "
                          "the package). The data directory is --data-dir / --dest, else "
                          "$SHINE_DATA, else ~/.cache/shine-jax/eth_ucy.")
    data_sub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    check = data_sub.add_parser(
        "check", help="verify presence, SHA256 and parsing of the eight files",
        description="Check that every expected ETH/UCY file is present, has its known SHA256 and "
        "that every line parses; print scene sizes. On failure: one line per problem (file and "
        "line number) and exit status 1.")
    check.add_argument("--data-dir", metavar="D", help="data directory (default: $SHINE_DATA, "
                       "else ~/.cache/shine-jax/eth_ucy)")
    check.set_defaults(func=_data_check)

    fetch = data_sub.add_parser(
        "fetch", help="download the eight files from a public mirror and verify them",
        description="Download the missing ETH/UCY files, verify each SHA256 and move them into "
        "place atomically; on any failure nothing is left behind. Files already present and "
        "valid are kept (no network needed).")
    fetch.add_argument("--dest", metavar="D", help="destination directory (default: "
                       "$SHINE_DATA, else ~/.cache/shine-jax/eth_ucy)")
    fetch.add_argument("--url-base", metavar="URL", default=DEFAULT_URL_BASE,
                       help="mirror holding the files (http(s):// or file://); default: "
                       "%(default)s")
    fetch.add_argument("--timeout", type=float, default=60.0, metavar="S",
                       help="per-file network timeout in seconds (default: %(default)s)")
    fetch.set_defaults(func=_data_fetch)
