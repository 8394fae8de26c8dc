"""The `shine` command line: help, exit codes, one-line errors without tracebacks."""

import os
import shutil
import subprocess
import sys

import pytest

from shine_cli import main


def shine(*args, env=None):
    return subprocess.run([sys.executable, "-m", "shine_cli", *args], capture_output=True,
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


def test_candidates_flag_parsing(capsys):
    from shine_cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["train", "--all"]).candidates == "ours"
    args = parser.parse_args(["train", "--test-scene", "eth", "--candidates", "reference"])
    assert args.candidates == "reference" and args.set == []
    args = parser.parse_args(["evaluate-prediction", "--candidates", "reference",
                              "--hard-subset", "1000", "--set", "candidates.n_samples=64"])
    assert (args.candidates, args.len_errors_subset, args.set, args.weights) == (
        "reference", 1000, ["candidates.n_samples=64"], None)
    assert parser.parse_args(["evaluate-prediction", "--len-errors-subset", "7"]
                             ).len_errors_subset == 7
    assert parser.parse_args(["evaluate-prediction"]).candidates == "ours"
    for bad in (["train", "--all", "--candidates", "paper"],
                ["evaluate-prediction", "--candidates", "paper"],
                ["evaluate-prediction", "--hard-subset", "0"],
                ["evaluate-prediction", "--len-errors-subset", "0"],
                ["evaluate-prediction", "--weights", "ours", "--checkpoint-dir", "d"]):
        with pytest.raises(SystemExit) as e:
            main(bad)
        assert e.value.code == 2
    assert "invalid choice: 'paper'" in capsys.readouterr().err


def test_evaluate_prediction_missing_reference_weights_is_one_line(monkeypatch, tmp_path,
                                                                   capsys):
    from shine_jax import checkpoint

    monkeypatch.setattr(checkpoint, "_weights_root", lambda: tmp_path)
    assert main(["evaluate-prediction", "--scenes", "zara1", "--weights", "reference",
                 "--data-dir", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"shine: error: no shipped reference-candidate weights for zara1; train them "
                   f"with shine train --candidates reference --test-scene zara1 --out "
                   f"{tmp_path / 'reference' / 'zara1.msgpack'}"]
