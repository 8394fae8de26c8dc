"""shine_cli.compile_cache: where SHINE_COMPILE_CACHE points, and that enable() sets JAX's
persistent cache there through JAX's environment variables (and nothing when it is off)."""

import subprocess
import sys
from pathlib import Path

from shine_cli import compile_cache


def test_cache_dir_from_the_environment(tmp_path):
    assert compile_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == (
        tmp_path / "shine-jax" / "xla")
    assert compile_cache.cache_dir({}) == Path.home() / ".cache" / "shine-jax" / "xla"
    for off in ("off", "0", "False", " no ", ""):
        assert compile_cache.cache_dir({"SHINE_COMPILE_CACHE": off}) is None
    assert compile_cache.cache_dir({"SHINE_COMPILE_CACHE": str(tmp_path / "c")}) == tmp_path / "c"


def test_enable_sets_the_persistent_cache(tmp_path):
    where, env = tmp_path / "c", {}
    assert compile_cache.enable({"SHINE_COMPILE_CACHE": str(where)}, target=env) == where
    assert where.is_dir() and env["JAX_COMPILATION_CACHE_DIR"] == str(where)
    assert float(env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]) == compile_cache.MIN_COMPILE_S
    env.clear()
    assert compile_cache.enable({"SHINE_COMPILE_CACHE": "off"}, target=env) is None and not env
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert compile_cache.enable({"SHINE_COMPILE_CACHE": str(blocked / "x")}, target=env) is None
    mine = {"JAX_COMPILATION_CACHE_DIR": "/theirs", "SHINE_COMPILE_CACHE": str(where)}
    assert compile_cache.enable(mine, target=env) == Path("/theirs") and not env


def test_jax_reads_the_variables_it_is_given(tmp_path):
    """The variables enable() sets are the ones jax reads at import (a fresh process)."""
    code = ("import os; from shine_cli import compile_cache; "
            f"compile_cache.enable({{'SHINE_COMPILE_CACHE': {str(tmp_path)!r}}}); "
            "import jax; print(jax.config.jax_compilation_cache_dir, "
            "jax.config.jax_persistent_cache_min_compile_time_secs)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [str(tmp_path), str(compile_cache.MIN_COMPILE_S)]
