"""Shared fixtures: the ETH/UCY data directory.

Searched in order: $SHINE_DATA, shared/data/eth_ucy beside the repository, the user cache.
"""

import os
from pathlib import Path

import pytest

# Parallel test workers must not each pre-allocate most of a GPU's memory.
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
# The suite compiles hundreds of small programs and runs each a few times: LLVM's expensive
# passes cost more compile time than they save (tests/test_planner.py, test_mpc.py,
# test_any_pedestrians.py and test_guidance.py together: 175 s -> 160 s on 2 cores, 2026-12-24).
# The backend's optimisation level 0 does the same for the rest of the LLVM pipeline (the six
# heaviest files, tests/test_planner.py, test_any_pedestrians.py, test_runtime.py, test_fuzz.py,
# test_diff.py and test_bench.py on 2 cores: 223 s -> 157 s, 2026-12-25; the suite's programs
# run for milliseconds, so slower code costs less than the compile saves).
# Tests only: the shipped step and every command compile with XLA's defaults.
for _flag in ("--xla_llvm_disable_expensive_passes=true", "--xla_backend_optimization_level=0"):
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()

# The `shine` commands' persistent compilation cache (shine_cli.compile_cache) stays off in
# the tests: no files in the user's cache, and every test's compile is its own.
os.environ["SHINE_COMPILE_CACHE"] = "off"

REPO = Path(__file__).resolve().parents[1]


def _data_dir() -> Path | None:
    from shine_train.eth_ucy import cache_dir

    for candidate in (os.environ.get("SHINE_DATA"), REPO.parent / "shared" / "data" / "eth_ucy",
                      cache_dir()):
        if candidate and (Path(candidate) / "biwi_eth.txt").is_file():
            return Path(candidate)
    return None


@pytest.fixture(scope="session")
def data_dir() -> Path:
    found = _data_dir()
    if found is None and os.environ.get("CI"):
        pytest.fail("ETH/UCY data not found in CI: SHINE_DATA must point at it")
    if found is None:
        pytest.skip("ETH/UCY data not found: set SHINE_DATA or run `shine data fetch`")
    return found


@pytest.fixture
def shine_fails(capsys, tmp_path):
    """run(command args...) -> stderr of a `shine` call that must fail at the boundary: a
    non-zero exit, no traceback, and nothing written to its --out (a fresh folder)."""
    from shine_cli import main

    def run(*args):
        out = tmp_path / "out"
        try:
            code = main([*args, "--out", str(out)])
        except SystemExit as e:
            code = e.code
        err = capsys.readouterr().err.strip()
        assert code != 0 and "Traceback" not in err and err
        assert not out.exists()
        return err

    return run
