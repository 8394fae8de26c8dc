"""`shine bench`: files and keys, seeded determinism, bad flags, sharding over CPU devices."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from shine_cli import main

KEYS = {"success_rate", "collision_rate", "timeout_rate", "path_length", "time_to_goal",
        "avg_speed", "path_irregularity", "avg_angular_velocity", "avg_acceleration", "avg_jerk",
        "passing"}


GUIDANCE_KEYS = {"classes_per_replan", "multi_class_share", "differs_from_len_share",
                 "differs_from_straight_share", "class_changes_per_episode"}


def test_bench_writes_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--episodes", "3", "--chunk", "2", "--set", "env.timeout_steps=30",
                 "--set", "env.plant=kinematic", "--planners", "social_force,lmpcc,gmpcc",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["planners"]) == {"social_force", "lmpcc", "gmpcc"}
    for entry in doc["planners"].values():
        assert KEYS <= set(entry) and {"relative", "ci95"} <= set(entry)
        assert set(entry["passing"]) == {"left", "right", "before", "after"}
        assert entry["n_episodes"] == 3
    assert doc["planners"]["social_force"]["relative"]["path_length"] in (1.0, None)
    # Closed-loop guidance statistics: only for the planner with guidance.
    assert doc["planners"]["social_force"]["guidance"] is None
    assert doc["planners"]["lmpcc"]["guidance"] is None
    guide = doc["planners"]["gmpcc"]["guidance"]
    assert GUIDANCE_KEYS <= set(guide) and set(guide["ci95"]) == GUIDANCE_KEYS
    assert guide["n_episodes"] == 3 and 3 <= guide["n_replans"] <= 90  # 30 steps at most
    assert 0.0 <= guide["classes_per_replan"] <= 4.0  # GuidanceConfig.n_paths
    for key in ("multi_class_share", "differs_from_len_share", "differs_from_straight_share"):
        assert 0.0 <= guide[key] <= 1.0, key
        lo, hi = guide["ci95"][key]
        assert 0.0 <= lo <= guide[key] <= hi <= 1.0, key
    assert guide["differs_from_len_share"] <= 0.25  # J_len itself, up to consistency and dwell
    assert guide["class_changes_per_episode"] >= 0.0
    for name in ("metrics.csv", "episodes.csv", "tables.md", "trajectories.png", "metrics.png",
                 "guidance_classes.png"):
        assert (out / name).stat().st_size > 0
    tables = (out / "tables.md").read_text()
    assert "Guidance classes in the closed loop" in tables and "| Guidance-MPCC (ours" in tables
    assert "Table II" in capsys.readouterr().out


def test_same_seed_same_metrics():
    from shine_sim import bench, env, metrics

    planner = bench.make_planner("social_force")
    config = env.EnvConfig(plant="kinematic", timeout_steps=40)

    def once():
        scen = env.make_scenarios("corridor", seed=3, n_episodes=2, n_peds=4)
        return metrics.batch_metrics(env.run_batch(planner, scen, config))

    a, b = once(), once()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_bench_choices_match_the_configs():
    """The CLI spells its choices out (no jax at --help); they must be the configs' own."""
    import argparse

    import shine_cli as cli
    from shine_cli import config
    from shine_jax import mpc
    from shine_sim.scenarios import SCENARIOS

    (subparsers,) = [a for a in cli.build_parser()._actions
                     if isinstance(a, argparse._SubParsersAction)]
    sub = subparsers.choices["bench"]
    choices = {a.dest: tuple(a.choices) for a in sub._actions if a.choices}
    from shine_sim import registry

    assert set(choices["scenario"]) == set(registry.SCENARIOS)
    assert set(SCENARIOS) == {n for n, f in registry.SCENARIOS.items() if f.source != "recordings"}
    assert set(config.MPC_SCHEDULES) == {"auto", *mpc.SCHEDULES}


@pytest.mark.parametrize("args", [["--planners", "shine,foo"], ["--episodes", "0"],
                                  ["--set", "env.plant=legs"], ["--scenario", "maze"],
                                  ["--scenario", "head_on", "--set", "n_peds=3"],
                                  ["--set", "planner.mpc.outer_iterations=0"],
                                  ["--set", "planner.mpc.on_failure=swerve"],
                                  ["--set", "planner.keep_previous_path=sometimes"]])
def test_bad_flags_one_line(args):
    r = subprocess.run([sys.executable, "-m", "shine_cli", "bench", *args],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and r.stderr.strip().splitlines()[-1].startswith("shine")


SHARDED = textwrap.dedent("""
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import jax, numpy as np
    from shine_sim import bench, env, metrics
    from shine_train import candidates as cand, eth_ucy, fit
    assert len(jax.devices()) == 2
    planner = bench.make_planner("social_force")
    config = env.EnvConfig(plant="kinematic", timeout_steps=30)
    scen = env.make_scenarios("corridor", seed=0, n_episodes=6, n_peds=4)
    one = metrics.batch_metrics(env.run_batch(planner, scen, config))
    many = metrics.batch_metrics(env.run_batch(planner, scen, config, device_list=jax.devices()))
    for k in one:
        np.testing.assert_allclose(one[k], many[k], rtol=1e-5, atol=1e-6, err_msg=k)
    if not CANDIDATES:
        print("ok"); raise SystemExit
    p = fit.load_problems(eth_ucy.leave_one_out("zara1").test, None, 12)
    cfg = cand.training_config(n_samples=16)
    a = cand.generate(jax.random.PRNGKey(0), p, cfg, chunk=8, buckets=())
    b = cand.generate(jax.random.PRNGKey(0), p, cfg, chunk=8, buckets=(), device_list=jax.devices())
    assert np.array_equal(a.h, b.h) and np.array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.length, b.length, rtol=1e-5)
    print("ok")
""")


def _run_sharded(data_dir, candidates: bool):
    env = {**os.environ, "SHINE_DATA": str(data_dir), "JAX_PLATFORMS": "cpu"}
    script = f"CANDIDATES = {candidates}\n" + SHARDED
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, env=env)


def test_sharded_episodes_equal_single_device(data_dir):
    r = _run_sharded(data_dir, candidates=False)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().endswith("ok")


@pytest.mark.slow
def test_sharded_equals_single_device(data_dir):
    """Episodes and training candidates, sharded over two host devices."""
    r = _run_sharded(data_dir, candidates=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().endswith("ok")


def test_batch_schedules_per_backend():
    from shine_sim import bench

    assert bench.batch_schedules("gpu") == ("fixed", "parallel", 5)
    assert bench.batch_schedules("cpu") == ("adaptive", "cond", 1)
    from shine_cli import config

    tree = config.resolve_tree(config.bench_base(), assignments=[
        "run.backup_schedule=parallel", "run.stage_unroll=2", "planner.mpc.outer_iterations=6"])
    planner = bench.make_planner("lmpcc", tree.planner)
    assert planner.config.backup_schedule == "parallel" and planner.config.mpc.stage_unroll == 2
    assert planner.config.kind == "lmpcc" and planner.config.mpc.outer_iterations == 6
    assert bench.make_planner("gmpcc").config.mpc.schedule == bench.batch_schedules()[0]
    assert bench.make_planner("lmpcc").config.mpc.outer_iterations == 16


def test_closed_loop_benchmark_knows_the_bench_planners():
    """benchmarks.closed_loop keeps its planner names literal (instant --help); they are the
    bench's."""
    from benchmarks import closed_loop
    from shine_sim import bench

    assert closed_loop.PLANNERS == bench.PLANNERS
    assert closed_loop.DEFAULT_PLANNERS == bench.DEFAULT_PLANNERS


@pytest.mark.parametrize("stream", [False, True])
def test_closed_loop_report_is_strict_json(tmp_path, stream):
    """benchmarks.closed_loop: one row per planner and size, its outcomes; no NaN in the file."""
    out = tmp_path / "cl"
    extra = ["--stream", "--stream-steps", "20"] if stream else []
    r = subprocess.run([sys.executable, "-m", "benchmarks.closed_loop", "--out", str(out),
                        "--planners", "social_force", "--episodes", "2", "--repeats", "0",
                        "--set", "env.plant=kinematic", "--set", "env.timeout_steps=30",
                        "--set", "planner.keep_previous_path=dwell", *extra],
                       capture_output=True, text=True, timeout=300,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 0, r.stderr[-2000:]

    def no_nan(token):
        raise AssertionError(f"non-standard JSON constant {token}")

    doc = json.loads((out / "closed_loop.json").read_text(), parse_constant=no_nan)
    assert doc["mode"] == ("stream" if stream else "batch")
    assert doc["keep_previous_path"] == "dwell" and doc["on_failure"] == "least_violation"
    (row,) = doc["rows"]
    assert {"episodes_per_minute", "ms_per_step", "success_rate", "collision_rate",
            "steps_run"} <= set(row)
    assert 0.0 <= row["success_rate"] <= 1.0 and 0.0 <= row["collision_rate"] <= 1.0
    if not stream:  # 30 steps: no episode succeeds, so the motion means are null, not NaN
        assert row["steps_run"] == 30 and row["avg_jerk"] is None
        assert row["guidance"] is None  # the Social Force robot has no guidance
        assert set(row["passing"]) == {"left", "right", "before", "after"}
        lines = (out / "episodes.csv").read_text().splitlines()  # one row per episode
        assert lines[0].startswith("planner,episode,outcome") and len(lines) == 3
        assert all(line.split(",")[2] in ("timeout", "collision") for line in lines[1:])
    else:
        assert not (out / "episodes.csv").exists()


@pytest.mark.slow  # 100 s: CI budget (the report is also run by benchmarks.passing_data)
def test_passing_data_report(tmp_path, data_dir):
    """benchmarks.passing_data: every source and row, fractions in [0, 1]; bad scene: one line."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "pd"
    r = subprocess.run([sys.executable, "-m", "benchmarks.passing_data", "--out", str(out),
                        "--scenes", "eth", "--per-scene", "24", "--data-dir", str(data_dir)],
                       capture_output=True, text=True, timeout=300, cwd=root)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "passing_data.json").read_text())
    assert set(doc["scenes"]) == {"eth"} and set(doc["pooled"]) == {"human", "J_len", "network"}
    for per in doc["pooled"].values():
        assert set(per) >= {"all", "crossing", "head-on", "human != J_len"}
        assert per["all"]["n"] > 0 and 0.0 <= per["all"]["after"] <= 1.0
    assert "| pooled | all |" in (out / "passing_data.md").read_text()
    assert (out / "passing_data.png").read_bytes()[:4] == b"\x89PNG"
    bad = subprocess.run([sys.executable, "-m", "benchmarks.passing_data", "--out",
                          str(tmp_path / "bad"), "--scenes", "mars"],
                         capture_output=True, text=True, timeout=120, cwd=root)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].startswith("error: unknown scene")
    assert not (tmp_path / "bad").exists()
