"""Helpers shared by the benchmark scripts (import before jax where threads matter)."""

from __future__ import annotations

import json
import os
from pathlib import Path


def limit_xla_to_one_thread() -> None:
    """One XLA CPU thread, for one-core latency targets; must run before jax is imported."""
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_multi_thread_eigen=false"
                               + " intra_op_parallelism_threads=1")


def write_report(out_dir: Path, name: str, report: dict) -> Path:
    """Write report as DIR/name (strict JSON: NaN -> null; atomically), creating DIR; say where."""
    from shine_jax.atomic import write_text
    from shine_sim.evaluation.metrics import json_safe

    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    write_text(path, json.dumps(json_safe(report), indent=2, allow_nan=False) + "\n")
    print(f"wrote {path}")
    return path


def add_config_arguments(parser):
    """--set KEY=VALUE, --config FILE and --print-config (the `shine` commands' own)."""
    from shine_jax import overrides

    return overrides.add_arguments(parser)


def resolve(args, base=None, *, values=None):
    """The config tree of a benchmark run (shine_cli.config.resolve): base (None: the
    default tree), --config files, values (the script's flags as {dotted key: value}), --set.
    Bad keys or values exit 2 with one line; --print-config prints the tree and exits 0."""
    from shine_cli import config

    return config.resolve(args, base, values=values)


def config_dict(tree) -> dict:
    """The tree as recorded under "config" in every result file."""
    from shine_jax import overrides

    return overrides.to_dict(tree)
