"""The one config tree: --set / --config / --print-config on every command, one-line errors,
derived quantities, defaults equal to the old construction, and a round trip through
metrics.json."""

import dataclasses
import json

import pytest

from shine_cli import config, main
from shine_jax import overrides


def _run(capsys, fn, argv):
    """(exit status, stdout, stderr lines) of a main that may exit."""
    try:
        code = fn(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_bench_defaults_equal_the_old_construction(monkeypatch, backend):
    """`shine bench` gives every planner exactly the PlannerConfig it got before the tree."""
    from shine_jax import guidance, mpc, planner
    from shine_sim.baselines import SocialForceRobotConfig
    from shine_sim.env import EnvConfig
    from shine_sim.evaluation import bench

    monkeypatch.setattr(bench, "batch_schedules", lambda b=None, o=bench.batch_schedules:
                        o(backend))
    tree = config.resolve_tree(config.bench_base())
    schedule, backup, unroll, algebra = bench.batch_schedules()
    for kind in ("lmpcc", "gmpcc", "shine"):
        old = planner.PlannerConfig(
            kind=kind, guidance=guidance.GuidanceConfig(),
            mpc=mpc.MPCConfig(schedule=schedule, stage_unroll=unroll, half_planes=False,
                              on_failure="brake", stage_algebra=algebra),
            backup_schedule=backup, keep_previous_path="never")
        assert dataclasses.replace(tree.planner, kind=kind) == old
    assert tree.env == EnvConfig(plant="planar", early_exit=True)
    assert tree.social_force_robot == SocialForceRobotConfig()
    if backend == "cpu":
        assert tree == config.bench_base()


def test_other_bases_equal_the_old_defaults():
    from shine_jax.mpc import MPCConfig
    from shine_jax.planner import PlannerConfig
    from shine_jax.prediction import KalmanConfig
    from shine_sim.evaluation.metrics import MetricsConfig
    from shine_train.candidates import CandidateConfig
    from shine_train.fit import TrainConfig

    for kind in ("lmpcc", "shine"):  # export / latency: the robot's planner
        tree = config.resolve_tree(config.planner_base(kind))
        assert tree.planner == PlannerConfig(kind=kind, prediction="kalman",
                                             keep_previous_path="dwell",
                                             inflation_confidence=0.95,
                                             kalman=KalmanConfig(acceleration_std=0.25),
                                             mpc=MPCConfig(on_failure="least_violation"))
        assert tree.planner == config.robot_planner(kind)
    tree = config.resolve_tree(config.offline_base())
    assert tree == config.offline_base()
    assert (tree.train, tree.candidates, tree.metrics) == (TrainConfig(), CandidateConfig(),
                                                           MetricsConfig())
    assert tree.planner == PlannerConfig()


def test_set_parses_by_type_and_derives_the_single_sources():
    tree = config.resolve_tree(config.offline_base(), assignments=[
        "planner.goal_grid=3,7", "train.candidate_buckets=", "train.candidate_sets=none",
        "env.social_force.walls=[[0,1,2,3]]", "planner.mpc.half_planes=yes",
        "planner.horizon_steps=20", "planner.dt=0.25", "env.robot_radius=0.4",
        "env.control_dt=0.1", "planner.pedestrian_margin=0.15", "planner.v_max=1.2"])
    assert tree.planner.goal_grid == (3, 7) and tree.train.candidate_buckets == ()
    assert tree.train.candidate_sets is None and tree.planner.mpc.half_planes is True
    assert tree.env.social_force.walls == ((0.0, 1.0, 2.0, 3.0),)
    g, m = tree.planner.guidance, tree.planner.mpc
    assert (g.horizon_steps, g.dt, m.horizon_steps, m.dt) == (20, 0.25, 20, 0.25)
    assert (tree.social_force_robot.horizon_steps, tree.social_force_robot.plan_dt) == (20, 0.25)
    assert g.robot_radius == tree.env.robot_radius == 0.4
    assert m.robot_radius == 0.4  # one robot body for guidance, MPC and the contact test
    assert m.control_period == tree.env.plant_config.control_dt == tree.env.social_force.dt \
        == tree.social_force_robot.social_force.dt == 0.1
    assert tree.planner.pedestrian_radius == tree.env.pedestrian_radius == 0.2
    assert m.pedestrian_radius == tree.planner.planning_radius == 0.35
    assert g.max_velocity == 1.2 and tree.planner.network.dt == pytest.approx(0.8)


@pytest.mark.parametrize("assignment, words", [
    ("planner.mpc.horizn_steps=3", ["unknown config key", "planner.horizon_steps"]),
    ("planner.guidance.robot_radius=0.4", ["derived", "set env.robot_radius"]),
    ("planner.guidance.horizon_steps=12", ["derived", "planner.horizon_steps"]),
    ("planner.mpc.v_max=1.0", ["derived", "planner.v_max"]),
    ("planner.robot_radius=0.4", ["derived", "set env.robot_radius"]),
    ("planner.mpc.half_planes=maybe", ["planner.mpc.half_planes", "true or false"]),
    ("planner.mpc.outer_iterations=many", ["planner.mpc.outer_iterations", "integer"]),
    ("planner.mpc.on_failure=swerve", ["on_failure", "least_violation"]),
    ("planner.goal_grid=1,2,3", ["planner.goal_grid", "2 values"]),
    ("planner=3", ["section", "planner."]),
    ("env.plant", ["KEY=VALUE"]),
])
def test_bad_key_or_value_is_one_line_exit_2(capsys, assignment, words):
    code, out, err = _run(capsys, main, ["bench", "--set", assignment])
    assert code == 2 and out == ""
    assert len(err) == 1 and err[0].startswith("shine bench: error: "), err
    for w in words:
        assert w in err[0], err


def test_print_config_and_files(capsys, tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text('scenario = "crossflow"\n[planner.mpc]\nhalf_planes = true\n'
                    'outer_iterations = 8\n[env]\nplant = "kinematic"\n')
    js = tmp_path / "part.json"
    js.write_text(json.dumps({"planner": {"mpc": {"outer_iterations": 4}}, "n_peds": 6}))
    code, out, _ = _run(capsys, main, ["bench", "--config", str(toml), "--config", str(js),
                                       "--set", "planner.keep_previous_path=dwell",
                                       "--episodes", "7", "--print-config"])
    assert code == 0
    tree = json.loads(out)
    assert tree["scenario"] == "crossflow" and tree["n_peds"] == 6 and tree["episodes"] == 7
    assert tree["planner"]["mpc"]["half_planes"] is True
    assert tree["planner"]["mpc"]["outer_iterations"] == 4  # the later file wins
    assert tree["env"]["plant"] == "kinematic"
    assert tree["planner"]["keep_previous_path"] == "dwell"
    # a file's unknown key, bad type or disagreeing derived value: one line, exit 2
    for body in ({"planner": {"mcp": {"dt": 0.1}}}, {"env": {"plant": 3}},
                 {"planner": {"guidance": {"robot_radius": 0.5}}}):
        js.write_text(json.dumps(body))
        code, _, err = _run(capsys, main, ["bench", "--config", str(js)])
        assert code == 2 and len(err) == 1 and err[0].startswith("shine bench: error:"), err
    code, _, err = _run(capsys, main, ["bench", "--config", str(tmp_path / "missing.toml")])
    assert code == 2 and "cannot read" in err[0]


@pytest.mark.parametrize("command", [["export", "--planner", "lmpcc"], ["latency"],
                                     ["train", "--all", "--quick"], ["evaluate-prediction"]])
def test_every_command_prints_its_tree(capsys, command):
    code, out, _ = _run(capsys, main, [*command, "--print-config",
                                       "--set", "planner.mpc.w_goal=3"])
    assert code == 0
    tree = json.loads(out)
    assert tree["planner"]["mpc"]["w_goal"] == 3.0
    if command[0] in ("export", "latency"):
        assert tree["planner"]["prediction"] == "kalman"
        assert tree["planner"]["kind"] == ("lmpcc" if "lmpcc" in command else "shine")
    if command[0] == "train":
        assert tree["train"]["epochs"] == 1 and tree["train"]["max_val_problems"] == 128


def test_train_quick_caps_validation_as_before(capsys):
    code, out, _ = _run(capsys, main, ["train", "--all", "--quick", "--print-config",
                                       "--set", "train.max_problems=100"])
    assert code == 0 and json.loads(out)["train"]["max_val_problems"] == 100


def test_benchmark_script_takes_the_same_options(capsys):
    from benchmarks import closed_loop

    code, out, _ = _run(capsys, closed_loop.main, ["--out", "unused", "--print-config",
                                                   "--set", "env.plant=kinematic"])
    assert code == 0 and json.loads(out)["env"]["plant"] == "kinematic"
    code, out, err = _run(capsys, closed_loop.main, ["--out", "unused",
                                                     "--set", "env.plnt=kinematic"])
    assert code == 2 and len(err) == 1 and "env.plant" in err[0], err


def test_round_trip_through_metrics_json(tmp_path, capsys):
    """The tree a tiny run records under "config", passed back with --config, is the same tree
    (resolved by --print-config: a second run would only repeat the first's compile; the same
    seed giving the same metrics is tests/test_bench.py's test_same_seed_same_metrics)."""
    a, b = tmp_path / "a", tmp_path / "b"
    # the Social Force robot: the cheapest closed loop to compile (two compiles here, one per
    # run); the recorded tree still carries every planner field (mpc.outer_iterations below)
    assert main(["bench", "--episodes", "2", "--planners", "social_force", "--seed", "3",
                 "--set", "env.timeout_steps=20", "--set", "env.plant=kinematic",
                 "--set", "planner.mpc.outer_iterations=4", "--out", str(a)]) == 0
    first = json.loads((a / "metrics.json").read_text())
    assert first["config"]["seed"] == 3 and first["config"]["env"]["timeout_steps"] == 20
    assert first["config"]["planner"]["mpc"]["outer_iterations"] == 4
    capsys.readouterr()
    try:
        code = main(["bench", "--planners", "social_force", "--config", str(a / "metrics.json"),
                     "--print-config", "--out", str(b)])
    except SystemExit as e:
        code = e.code
    assert code in (0, None) and not b.exists()
    assert json.loads(capsys.readouterr().out) == first["config"]


def test_overrides_module_is_generic():
    """shine_jax.overrides works on any frozen dataclass tree (no simulator needed)."""

    @dataclasses.dataclass(frozen=True)
    class Leaf:
        x: float = 1.0
        n: int | None = None

        def __post_init__(self):
            if self.x < 0:
                raise ValueError("x must be >= 0")

    @dataclasses.dataclass(frozen=True)
    class Root:
        leaf: Leaf = Leaf()
        name: str = "a"

    root = overrides.resolve(Root(), assignments=["leaf.x=2", "leaf.n=none"],
                             files=[{"name": "b"}])
    assert root == Root(Leaf(2.0, None), "b")
    assert overrides.to_dict(root) == {"leaf": {"x": 2.0, "n": None}, "name": "b"}
    with pytest.raises(overrides.ConfigError, match="leaf: x must be >= 0"):
        overrides.resolve(Root(), assignments=["leaf.x=-1"])
    with pytest.raises(overrides.ConfigError, match="nearest: leaf.x"):
        overrides.resolve(Root(), assignments=["leaf.y=1"])
