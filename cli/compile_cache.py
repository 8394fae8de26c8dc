"""The persistent compilation cache of the `shine` commands: a compiled step, episode batch or
training program is written to disk once and loaded by later runs of the same shapes and
settings (JAX's persistent cache keys on the program, the compile options and the backend), so
a second `shine bench` or `shine latency` skips XLA's compile (on a GPU 30-120 s a planner).

SHINE_COMPILE_CACHE: unset, the directory ${XDG_CACHE_HOME:-~/.cache}/shine-jax/xla; "off" (or
"0", "false", "no", ""): no cache; anything else: that directory. A JAX_COMPILATION_CACHE_DIR
of the user's own wins over both. Compiles shorter than MIN_COMPILE_S are not written. With the
cache on, a command's "compile" seconds are the load time on a hit (result files record the
cache directory under "compile_cache"); SHINE_COMPILE_CACHE=off times the compile itself.
Set through JAX's environment variables, so enabling it imports nothing.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path

ENV = "SHINE_COMPILE_CACHE"
OFF = ("off", "0", "false", "no", "")
MIN_COMPILE_S = 1.0  # shorter compiles are not worth a file


def cache_dir(environ: Mapping[str, str] = os.environ) -> Path | None:
    """The cache directory SHINE_COMPILE_CACHE names (None: off)."""
    value = environ.get(ENV)
    if value is None:
        base = environ.get("XDG_CACHE_HOME")
        if not base:
            try:
                base = str(Path.home() / ".cache")
            except RuntimeError:  # no home directory: no cache
                return None
        return Path(base) / "shine-jax" / "xla"
    if value.strip().lower() in OFF:
        return None
    return Path(value).expanduser()


def enable(environ: Mapping[str, str] = os.environ, *,
           target: dict | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on at cache_dir(environ), through JAX's
    environment variables in target (default os.environ; read when jax is imported, or set on
    jax.config when it already is); returns the directory, or None when it is off or cannot be
    created (the command then compiles as without it). A user's own
    JAX_COMPILATION_CACHE_DIR is left as it is."""
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(environ["JAX_COMPILATION_CACHE_DIR"])
    path = cache_dir(environ)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    settings = {"jax_compilation_cache_dir": str(path),
                "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_S,
                "jax_persistent_cache_min_entry_size_bytes": 0}
    env = os.environ if target is None else target
    for name, value in settings.items():
        env[name.upper()] = str(value)
    if target is None and "jax" in sys.modules:
        import jax

        for name, value in settings.items():
            jax.config.update(name, value)
    return path

