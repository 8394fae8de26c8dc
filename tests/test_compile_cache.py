"""shine_cli.compile_cache: where SHINE_COMPILE_CACHE points, and that enable() sets JAX's
persistent cache there (and nothing when it is off)."""

from pathlib import Path

from shine_cli import compile_cache


def test_cache_dir_from_the_environment(tmp_path):
    assert compile_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == (
        tmp_path / "shine-jax" / "xla")
    assert compile_cache.cache_dir({}) == Path.home() / ".cache" / "shine-jax" / "xla"
    for off in ("off", "0", "False", " no ", ""):
        assert compile_cache.cache_dir({"SHINE_COMPILE_CACHE": off}) is None
    assert compile_cache.cache_dir({"SHINE_COMPILE_CACHE": str(tmp_path / "c")}) == tmp_path / "c"


def test_enable_sets_the_persistent_cache(tmp_path, monkeypatch):
    import jax

    updates = {}
    monkeypatch.setattr(jax.config, "update", lambda k, v: updates.__setitem__(k, v))
    where = tmp_path / "c"
    assert compile_cache.enable({"SHINE_COMPILE_CACHE": str(where)}) == where and where.is_dir()
    assert updates["jax_compilation_cache_dir"] == str(where)
    assert updates["jax_persistent_cache_min_compile_time_secs"] == compile_cache.MIN_COMPILE_S
    updates.clear()
    assert compile_cache.enable({"SHINE_COMPILE_CACHE": "off"}) is None and not updates
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert compile_cache.enable({"SHINE_COMPILE_CACHE": str(blocked / "x")}) is None
    assert not updates
