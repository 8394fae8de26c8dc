"""benchmarks.long_run: windows of the refilled corridor, flags and memory per window."""

import json

import pytest


@pytest.mark.slow  # 9 s of CI; run with -m slow
def test_long_run_report(tmp_path):
    from benchmarks import long_run

    assert long_run.main(["--out", str(tmp_path), "--planner", "social_force", "--steps", "400",
                          "--slots", "2", "--window", "100", "--set", "env.plant=kinematic"]) == 0
    report = json.loads((tmp_path / "long_run.json").read_text())
    assert report["control_steps"] == 400 and report["windows"] == 2
    assert report["non_finite_episodes"] == 0
    assert report["command_limits"] is None  # the Social Force robot has no MPC limits
    assert [r["seed"] for r in report["rows"]] == [0, 1]
    assert all(r["resident_mb"] > 0 for r in report["rows"])
    assert (tmp_path / "long_run.png").stat().st_size > 0
    assert report["config"]["env"]["plant"] == "kinematic" and report["plant"] == "kinematic"
