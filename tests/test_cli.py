"""The `shine` command line: help, exit codes, one-line errors without tracebacks."""

import os
import shutil
import subprocess
import sys

import pytest

from shine_jax.cli import main


def shine(*args, env=None):
    return subprocess.run([sys.executable, "-m", "shine_jax.cli", *args], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=120)


@pytest.mark.parametrize("args", [[], ["data"], ["data", "check"], ["data", "fetch"]])
def test_help(args, capsys):
    with pytest.raises(SystemExit) as e:
        main([*args, "--help"])
    assert e.value.code == 0
    assert "usage: shine" in capsys.readouterr().out


def test_data_check_ok(data_dir, capsys):
    assert main(["data", "check", "--data-dir", str(data_dir)]) == 0
    out = capsys.readouterr().out
    assert "all 8 files present" in out and "univ" in out


def test_data_check_failure_is_one_line_per_problem_without_traceback(data_dir, tmp_path):
    for name in ("biwi_eth.txt", "biwi_hotel.txt"):
        shutil.copy(data_dir / name, tmp_path / name)
    with open(tmp_path / "biwi_eth.txt", "a") as f:
        f.write("oops\n")
    result = shine("data", "check", env={"SHINE_DATA": str(tmp_path)})
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr
    assert "biwi_eth.txt:5493: expected 4 fields (frame track x y), got 1" in lines
    assert sum("missing from" in line for line in lines) == 6
    assert lines[-1].startswith("shine: error: 8 problem(s)")
    assert result.stdout == ""


def test_data_fetch_cli(data_dir, tmp_path):
    dest = tmp_path / "d"
    ok = shine("data", "fetch", "--dest", str(dest), "--url-base", data_dir.as_uri())
    assert ok.returncode == 0, ok.stderr
    assert "8 downloaded" in ok.stdout
    bad = shine("data", "fetch", "--dest", str(tmp_path / "e"), "--url-base", "file:///nowhere")
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert bad.stderr.startswith("shine: error: ") and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_usage_error_exit_code(capsys):
    with pytest.raises(SystemExit) as e:
        main(["data", "frobnicate"])
    assert e.value.code == 2
