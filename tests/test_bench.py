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
                 "differs_from_straight_share", "class_changes_per_episode", "class_lost_share"}


def test_bench_writes_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--episodes", "3", "--chunk", "2", "--set", "env.timeout_steps=30",
                 "--set", "env.plant=kinematic", "--planners", "social_force,gmpcc",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    # two planners (a third, lmpcc, would be a third compile; LMPCC's closed loop in CI:
    # tests/test_diff.py's loop and the fuzzed exported step)
    assert set(doc["planners"]) == {"social_force", "gmpcc"}
    for entry in doc["planners"].values():
        assert KEYS <= set(entry) and {"relative", "ci95"} <= set(entry)
        assert set(entry["passing"]) == {"left", "right", "before", "after"}
        assert entry["n_episodes"] == 3
    assert doc["planners"]["social_force"]["relative"]["path_length"] in (1.0, None)
    # Closed-loop guidance statistics: only for the planner with guidance.
    assert doc["planners"]["social_force"]["guidance"] is None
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
    from shine_sim import env
    from shine_sim.evaluation import bench, metrics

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
    from shine_sim import env
    from shine_sim.evaluation import bench, metrics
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


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# sharding is one device_list argument of env.run_batch;
# `shine bench --devices N` in CI: none.
@pytest.mark.slow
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
    from shine_sim.evaluation import bench

    assert bench.default_chunk(10_000, "gpu") == 4096 and bench.default_chunk(300, "gpu") == 300
    assert bench.default_chunk(10_000, "cpu") == 50 and bench.default_chunk(8, "cpu") == 8
    assert bench.batch_schedules("gpu") == ("fixed", "parallel", 5, "kernel")
    assert bench.batch_schedules("cpu") == ("adaptive", "cond", 1, "matrix")
    from shine_cli import config

    tree = config.resolve_tree(config.bench_base(), assignments=[
        "run.backup_schedule=parallel", "run.stage_unroll=2", "planner.mpc.outer_iterations=6"])
    planner = bench.make_planner("lmpcc", tree.planner)
    assert planner.config.backup_schedule == "parallel" and planner.config.mpc.stage_unroll == 2
    assert planner.config.mpc.stage_algebra == bench.batch_schedules()[3]
    assert planner.config.kind == "lmpcc" and planner.config.mpc.outer_iterations == 6
    assert bench.make_planner("gmpcc").config.mpc.schedule == bench.batch_schedules()[0]
    assert bench.make_planner("lmpcc").config.mpc.outer_iterations == 16


def test_closed_loop_benchmark_knows_the_bench_planners():
    """benchmarks.closed_loop keeps its planner names literal (instant --help); they are the
    bench's."""
    from benchmarks import closed_loop
    from shine_sim.evaluation import bench

    assert closed_loop.PLANNERS == bench.PLANNERS
    assert closed_loop.DEFAULT_PLANNERS == bench.DEFAULT_PLANNERS


# The batch mode is slow (15 s on 2 cores, 2026-12-24; cut for CI's budget): the batched
# closed loop's report in CI is test_bench_writes_tables_and_figures.
@pytest.mark.parametrize("stream", [pytest.param(False, marks=pytest.mark.slow), True])
def test_closed_loop_report_is_strict_json(tmp_path, stream):
    """benchmarks.closed_loop on 2 corridor episodes with a 30-step (1.5 s) timeout: no episode
    can reach the goal 25 m away or meet anyone, so the counts are known exactly: a batch runs
    30 steps, both episodes time out after exactly 1.5 s with no encounter (motion means and
    passing fractions null, not NaN); a 45-step stream finishes exactly the 2 first episodes
    (the refills run 15 steps). Path lengths: pinned to the values measured (2026-12-24)."""
    out = tmp_path / "cl"
    extra = ["--stream", "--stream-steps", "45"] if stream else []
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
    assert doc["timeout_steps"] == 30 and doc["plant"] == "kinematic"
    (row,) = doc["rows"]
    assert (row["planner"], row["episodes"], row["finished"]) == ("social_force", 2, 2)
    assert (row["success_rate"], row["collision_rate"]) == (0.0, 0.0)
    assert row["episodes_per_minute"] > 0 and row["ms_per_step"] > 0
    if stream:
        assert row["steps_run"] == 45
        assert not {"avg_jerk", "passing", "guidance"} & set(row)
        assert not (out / "episodes.csv").exists()
        return
    assert row["steps_run"] == 30 and row["n_encounters"] == 0
    assert row["avg_speed"] is row["avg_acceleration"] is row["avg_jerk"] is None
    assert row["passing"] == dict.fromkeys(("left", "right", "before", "after"))
    assert row["guidance"] is None  # the Social Force robot has no guidance
    lines = (out / "episodes.csv").read_text().splitlines()  # one row per episode
    head, *rows = [line.split(",") for line in lines]
    assert head[:3] == ["planner", "episode", "outcome"] and len(rows) == 2
    col = {name: i for i, name in enumerate(head)}
    for i, cells in enumerate(rows):
        assert cells[:3] == ["social_force", str(i), "timeout"]
        assert float(cells[col["time_to_goal"]]) == 1.5  # 30 periods of 0.05 s
        length = float(cells[col["path_length"]])
        assert float(cells[col["avg_speed"]]) == pytest.approx(length / 1.5, rel=1e-4)
        assert [cells[col[k]] for k in ("n_encounters", "n_left", "n_right", "n_before",
                                        "n_after")] == ["0"] * 5
    lengths = [float(cells[col["path_length"]]) for cells in rows]
    np.testing.assert_allclose(lengths, [1.89981, 1.96147], rtol=1e-3)


def _encounters():
    """Two hand-made training problems (12 steps of 0.4 s) and their candidate sets.

    The human walks +x along y = 0 at 1.25 m/s. Neighbours: A crosses at x = 3 walking +y
    (at y = -1.5 when the human reaches x = 3: the human passes in front), B stands at
    (2.2, 1.5) (passed in front, 1.5 m away), C walks on the path but is masked, D (head-on) and
    E (same direction) walk 5 m to the side (never within the 2 m encounter radius).
    Candidates: 0 the human's path, 1 a slower path (0.75 m/s) that reaches x = 3 after A
    passed (behind A, still in front of B), 2 unused. Problem 0 has both (J_len picks the
    shorter 1, the network's costs pick 0); problem 1 has only candidate 1 (one class: not
    counted), and the human walks it.
    """
    from types import SimpleNamespace

    k = np.arange(13.0)
    human = np.stack([0.5 * k, 0 * k], -1)
    slow = np.stack([0.3 * k, 0 * k], -1)
    a = np.stack([3 + 0 * k, -4.5 + 0.5 * k], -1)
    b = np.stack([2.2 + 0 * k, 1.5 + 0 * k], -1)
    c = human + [0.0, 0.3]
    d = np.stack([10 - 0.5 * k, 5 + 0 * k], -1)
    e = np.stack([0.5 * k, -5 + 0 * k], -1)
    neighbours = np.stack([a, b, c, d, e])
    h = np.zeros((2, 3, 5))
    h[:, 0, 0], h[:, 1, 0] = 0.5, -0.5  # the two paths differ on A only (and on masked C)
    h[:, 1, 2] = 1.0
    problems = SimpleNamespace(robot_future=np.stack([human, slow]),
                               neighbour_future=np.stack([neighbours, neighbours]),
                               neighbour_mask=np.array([[1, 1, 0, 1, 1]] * 2, bool))
    candidates = SimpleNamespace(
        valid=np.array([[1, 1, 0], [0, 1, 0]], bool),
        length=np.array([[6.0, 3.6, 0.0], [6.0, 3.6, 0.0]]),
        paths=np.stack([np.stack([human, slow, 0 * human])] * 2),
        h=h, human_h=h[[0, 1], [0, 1]])
    costs = np.array([[0.1, 0.9, 0.0], [0.1, 0.9, 0.0]])  # the unused slot's 0 must not count
    return problems, candidates, costs


def test_passing_data_counts_on_hand_made_encounters():
    """benchmarks.passing_data's counts, fractions and table on _encounters, worked out by hand:
    the human's path and the network's pick pass A and B in front (0 of 2 behind), J_len's pick
    passes behind A (1 of 2); only problem 0 counts; C is masked, D and E too far away."""
    from benchmarks import passing_data as pd
    from shine_sim.evaluation.metrics import MetricsConfig

    problems, candidates, costs = _encounters()
    geometry = pd.encounter_geometry(problems.robot_future, problems.neighbour_future, 0.1, 0.4)
    assert {g: m[0].tolist() for g, m in geometry.items()} == {
        "all": [True] * 5, "crossing": [True, False, False, False, False],
        "head-on": [False, False, False, True, False],
        "same direction": [False, False, True, False, True],
        "standing": [False, True, False, False, False]}
    counts = pd.scene_counts(problems, candidates, costs, MetricsConfig(), 0.4)
    front = {"all": [0, 2], "crossing": [0, 1], "head-on": [0, 0], "same direction": [0, 0],
             "standing": [0, 1], "human != J_len": [0, 1], "network != J_len": [0, 1]}
    behind_a = {**front, "all": [1, 2], "crossing": [1, 1], "human != J_len": [1, 1],
                "network != J_len": [1, 1]}
    assert counts == {"human": front, "J_len": behind_a, "network": front}
    rows = pd.fractions(counts)
    z2 = 1.959963984540054 ** 2  # Wilson bounds of 0/1 and 1/1: z^2 / (1 + z^2), 1 / (1 + z^2)
    assert rows["J_len"]["crossing"]["after"] == 1.0 and rows["J_len"]["all"]["after"] == 0.5
    np.testing.assert_allclose(rows["J_len"]["crossing"]["ci95"], [1 / (1 + z2), 1.0])
    np.testing.assert_allclose(rows["human"]["crossing"]["ci95"], [0.0, z2 / (1 + z2)])
    assert rows["human"]["head-on"] == {"after": None, "n": 0, "ci95": None}
    table = pd.markdown({"scenes": {"s": rows}, "pooled": rows}).splitlines()
    assert "| s | crossing | 0.000 [0.000, 0.793] (n=1) | 1.000 [0.207, 1.000] (n=1) | " \
           "0.000 [0.000, 0.793] (n=1) |" in table
    assert "| pooled | head-on | - | - | - |" in table


@pytest.mark.slow  # 100 s: CI budget (the report is also run by benchmarks.passing_data)
def test_passing_data_report(tmp_path, data_dir):
    """benchmarks.passing_data end to end on 24 eth problems: every source and row; pooled equals
    the one scene; the geometries partition the encounters (behind and total counts add up to
    "all"); each interval is the Wilson interval of its counts; the table renders the JSON; a
    bad scene: one line. (Values: test_passing_data_counts_on_hand_made_encounters.)"""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "pd"
    r = subprocess.run([sys.executable, "-m", "benchmarks.passing_data", "--out", str(out),
                        "--scenes", "eth", "--per-scene", "24", "--data-dir", str(data_dir)],
                       capture_output=True, text=True, timeout=300, cwd=root)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "passing_data.json").read_text())
    assert set(doc["scenes"]) == {"eth"} and set(doc["pooled"]) == {"human", "J_len", "network"}
    assert doc["pooled"] == doc["scenes"]["eth"]  # one scene: pooled is that scene
    assert 0 < doc["multi_class_problems"] <= 24
    from benchmarks.passing_data import GEOMETRIES, markdown
    from shine_sim.evaluation.stats import wilson_interval

    for source, per in doc["pooled"].items():
        assert set(per) == {*GEOMETRIES, "human != J_len", "network != J_len"}
        kn = {g: (round(e["after"] * e["n"]) if e["n"] else 0, e["n"]) for g, e in per.items()}
        # The geometries split every encounter: counts (behind and all) add up to "all".
        assert tuple(map(sum, zip(*(kn[g] for g in GEOMETRIES[1:]), strict=True))) == kn["all"]
        assert kn["all"][1] > 0, source
        for g, (k, n) in kn.items():
            assert n <= kn["all"][1], (source, g)
            if n:
                np.testing.assert_allclose(per[g]["ci95"], wilson_interval(k, n))
    assert (out / "passing_data.md").read_text() == markdown(doc)
    assert (out / "passing_data.png").read_bytes()[:4] == b"\x89PNG"
    bad = subprocess.run([sys.executable, "-m", "benchmarks.passing_data", "--out",
                          str(tmp_path / "bad"), "--scenes", "mars"],
                         capture_output=True, text=True, timeout=120, cwd=root)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].startswith("error: unknown scene")
    assert not (tmp_path / "bad").exists()


def test_passing_data_intervals_cluster_by_the_ego_pedestrian():
    import numpy as np

    from benchmarks import passing_data as pd
    from shine_sim.evaluation import stats

    # Four problems: two windows of person A (the same encounter twice), two of person B.
    counts = {"human": {"all": (np.array([1, 1, 0, 1]), np.array([1, 1, 2, 2]))}}
    per = pd.clustered(counts, ["A", "A", "B", "B"])
    np.testing.assert_array_equal(per["human"]["all"], [[2, 1], [2, 4]])
    out = pd.clustered_intervals(per)["human"]["all"]
    value, (lo, hi) = stats.ratio_interval(np.array([2, 1]), np.array([2, 4]))
    assert out["after"] == value == 0.5 and out["clusters"] == 2
    assert out["ci95"] == [max(0.0, lo), min(1.0, hi)]
    # one cluster: no interval; no encounters: no value
    one = pd.clustered_intervals(pd.clustered(counts, ["A"] * 4))["human"]["all"]
    assert one["after"] == 0.5 and one["ci95"] is None
    none = pd.clustered_intervals(pd.clustered(
        {"human": {"all": (np.zeros(2, int), np.zeros(2, int))}}, ["A", "B"]))["human"]["all"]
    assert none["after"] is None and none["clusters"] == 0


def test_gpu_auto_algebra_gives_way_to_the_unrolled_derivative(monkeypatch):
    """On a GPU "auto" picks the stage kernels, except where the MPC's derivative is "unrolled"
    (the kernels have no derivative rule): there the scalar algebra, the same arithmetic."""
    from shine_cli import config
    from shine_sim.evaluation import bench

    monkeypatch.setattr(bench, "batch_schedules", lambda b=None, o=bench.batch_schedules:
                        o("gpu"))
    assert config.resolve_tree(config.bench_base()).planner.mpc.stage_algebra == "kernel"
    tree = config.resolve_tree(config.bench_base(),
                               assignments=["planner.mpc.derivative=unrolled"])
    assert tree.planner.mpc.stage_algebra == "scalar"
    tree = config.resolve_tree(config.bench_base(), assignments=["run.stage_algebra=matrix"])
    assert tree.planner.mpc.stage_algebra == "matrix"
