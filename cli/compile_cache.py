"""The persistent compilation cache of the `shine` commands: a compiled step, episode batch or
training program is written to disk once and loaded by later runs of the same shapes and
settings (JAX's persistent cache keys on the program, the compile options and the backend), so
a second `shine bench` or `shine latency` skips XLA's compile (on a GPU 30-120 s a planner).

SHINE_COMPILE_CACHE: unset, the directory ${XDG_CACHE_HOME:-~/.cache}/shine-jax/xla; "off" (or
"0", "false", "no", ""): no cache; anything else: that directory. Compiles shorter than
MIN_COMPILE_S are not written. With the cache on, a command's "compile" seconds are the load
time on a hit; SHINE_COMPILE_CACHE=off times the compile itself.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

ENV = "SHINE_COMPILE_CACHE"
OFF = ("off", "0", "false", "no", "")
MIN_COMPILE_S = 1.0  # shorter compiles are not worth a file


def cache_dir(environ: Mapping[str, str] = os.environ) -> Path | None:
    """The cache directory SHINE_COMPILE_CACHE names (None: off)."""
    value = environ.get(ENV)
    if value is None:
        base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        return Path(base) / "shine-jax" / "xla"
    if value.strip().lower() in OFF:
        return None
    return Path(value).expanduser()


def enable(environ: Mapping[str, str] = os.environ) -> Path | None:
    """Turn JAX's persistent compilation cache on at cache_dir(environ); returns the directory,
    or None when it is off or cannot be created (the command then compiles as without it)."""
    path = cache_dir(environ)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
