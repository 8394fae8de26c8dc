"""Issue 39 item 3: the parameters that decide outcomes (the planning radius's allowance, the
speed limit) and the success-time Pareto objective (shine_lab.diff), tune's paired time to goal
and its verdict (shine_lab.tune)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_lab import diff
from shine_sim import env, scenarios
from shine_sim.evaluation import bench

S = 100  # rows of the hand-made episodes (5 s at 20 Hz)


def _walk(speed: float, *, goal_x: float = 4.0, hit_row: int | None = None):
    """episode_rows-like output of a robot walking along +x at `speed` m/s from the origin
    toward a goal circle (radius 0.5) at (goal_x, 0): frozen from the row it arrives; with
    hit_row, a pedestrian stands on the robot from that row on (a collision: frozen there);
    otherwise the pedestrian is 5 m to the side."""
    dt = env.EnvConfig().control_dt
    x = speed * dt * np.arange(S + 1)
    end = None
    arrived = np.nonzero(np.abs(x - goal_x) < 0.5)[0]
    if hit_row is not None:
        end = hit_row
    elif arrived.size:
        end = int(arrived[0])
    active = np.ones(S + 1, bool)
    if end is not None:
        x[end:] = x[end]
        active[end + 1:] = False
    pose = np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)
    vel = np.stack([np.where(active, speed, 0.0), np.zeros_like(x)], -1)
    peds = np.tile(np.array([[0.0, 5.0]]), (S + 1, 1, 1))
    if hit_row is not None:
        peds[hit_row:, 0] = pose[hit_row:, :2] + np.array([0.1, 0.0])
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    collided = jnp.asarray(hit_row is not None)
    reached = jnp.asarray(hit_row is None and arrived.size > 0)
    return (f(pose), f(vel), f(peds), jnp.asarray(active), collided, reached)


def _scenario(goal_x: float = 4.0):
    sc = scenarios.head_on_switch()
    return sc.replace(goal=jnp.array([goal_x, 0.0], jnp.float32))


def test_pareto_objective_prefers_arriving_sooner_and_not_colliding():
    """Hand-made rows: at equal collisions (none) the episode that arrives sooner scores lower;
    at equal time (neither arrives within the rows) the one without a collision scores lower;
    lambda = 0.05 per s makes one collision worth 20 s."""
    cfg = diff.DiffConfig(steps=S, window=0, objective="pareto")
    env_config = env.EnvConfig()
    sc = _scenario()
    terms = lambda rows, sc=sc: diff.episode_terms(rows, sc, env_config, cfg)  # noqa: E731
    fast, slow = terms(_walk(1.5)), terms(_walk(1.0))
    assert bool(fast.reached) and bool(slow.reached)
    assert float(fast.time_soft) < float(slow.time_soft) < S * env_config.control_dt
    assert abs(float(fast.collision_soft) - float(slow.collision_soft)) < 1e-6
    assert float(fast.objective) < float(slow.objective)
    # The soft time is the arrival time to within the indicator's tail (0.25 m at 1 m/s).
    assert float(slow.time_soft) == pytest.approx(3.5, abs=0.3)

    far = _scenario(goal_x=14.0)  # neither arrives within the rows: equal (censored) time
    clear, hit = terms(_walk(0.5, goal_x=14.0), far), terms(_walk(0.5, goal_x=14.0,
                                                                  hit_row=50), far)
    assert float(clear.time_soft) == pytest.approx(float(hit.time_soft), rel=1e-6)
    assert float(hit.collision_soft) > 0.9 and float(clear.collision_soft) < 1e-6
    assert float(clear.objective) < float(hit.objective)
    assert float(hit.objective - clear.objective) == pytest.approx(
        float(hit.collision_soft - clear.collision_soft))
    assert cfg.time_weight == 0.05  # one collision = 1 / 0.05 = 20 s


def test_new_parameters_resolve_and_round_trip_into_the_fields_the_planner_reads():
    from shine_cli import config
    from shine_lab import tune

    tree = config.resolve_tree(config.bench_base(), values={"planner.kind": "shine"})
    names = tune.check_params("mpc.weights,consistency,pedestrian_margin,v_max", tree.planner)
    assert names[-3:] == ("consistency", "pedestrian_margin", "v_max")
    assert diff.resolve_names("planner.v_max", tree.planner) == ("v_max",)
    theta = diff.initial_theta(names, tree.planner, tree.env)
    assert diff.natural(theta)["pedestrian_margin"] == pytest.approx(0.1)
    assert diff.natural(theta)["v_max"] == pytest.approx(1.5)
    theta = dict(theta, pedestrian_margin=jnp.log(jnp.float32(0.15)),
                 v_max=jnp.log(jnp.float32(1.2)))
    tuned = tune.tuned_tree(tree, theta, config.DERIVED).planner
    assert tuned.pedestrian_margin == pytest.approx(0.15)
    assert tuned.mpc.pedestrian_radius == pytest.approx(0.2 + 0.15)  # one source
    assert tuned.v_max == pytest.approx(1.2)
    assert tuned.mpc.v_max == pytest.approx(1.2)
    assert tuned.guidance.max_velocity == pytest.approx(1.2)
    # A margin beyond inflation_max (0.3) raises it too (PlannerConfig requires it).
    wide = tune.tuned_tree(tree, dict(theta, pedestrian_margin=jnp.log(jnp.float32(0.4))),
                           config.DERIVED).planner
    assert wide.pedestrian_margin == pytest.approx(0.4)
    assert wide.inflation_max == pytest.approx(0.4)
    assert "pedestrian_margin" not in tune.NON_SMOOTH and "v_max" not in tune.NON_SMOOTH


def test_speed_limit_is_projected_onto_the_plants_top_speed():
    cfg = env.EnvConfig()
    bounds = diff.upper_bounds(("v_max", "pedestrian_margin"), cfg)
    assert bounds == {"v_max": cfg.plant_config.v_max}
    assert diff.upper_bounds(("pedestrian_margin",), cfg) == {}
    theta = {"v_max": jnp.log(jnp.float32(3.0)), "pedestrian_margin": jnp.log(jnp.float32(5.0))}
    out = diff.natural(diff.project(theta, bounds))
    assert out["v_max"] == pytest.approx(cfg.plant_config.v_max)
    assert out["pedestrian_margin"] == pytest.approx(5.0)  # unbounded: unchanged
    below = {"v_max": jnp.log(jnp.float32(1.2))}
    assert diff.natural(diff.project(below, bounds))["v_max"] == pytest.approx(1.2)


def test_problem_speed_limit_is_the_configured_one():
    """mpc.solve with Problem.v_max = 1.1 is the solve of an MPCConfig with v_max = 1.1 (the
    constraints, the command's clip, the warm starts and the straight reference follow it)."""
    from shine_jax import mpc

    state = jnp.array([0.0, 0.0, 0.0, 1.0])
    goal = jnp.array([8.0, 0.5])
    n = mpc.MPCConfig().horizon_steps
    peds = jnp.stack([jnp.array([3.0, -0.6]) + jnp.array([-0.5, 0.0]) * 0.2 * k
                      for k in range(n + 1)])[None]
    slow = mpc.MPCConfig(v_max=1.1)
    solve = jax.jit(lambda p, c: mpc.solve(p, c), static_argnums=1)
    configured = solve(mpc.make_problem(state, goal, peds, config=slow), slow)
    tuned = solve(mpc.make_problem(state, goal, peds, config=mpc.MPCConfig(),
                                   v_max=jnp.float32(1.1)), mpc.MPCConfig())
    np.testing.assert_allclose(np.asarray(tuned.controls), np.asarray(configured.controls),
                               atol=1e-5)
    np.testing.assert_allclose(np.asarray(tuned.command), np.asarray(configured.command),
                               atol=1e-5)
    assert float(jnp.max(tuned.states[:, 3])) <= 1.1 + 1e-3


@pytest.mark.slow
def test_tunable_margin_and_speed_limit_are_the_configured_step():
    """Six Guidance-MPCC steps: Tunable arrays equal to the config's values give the configured
    episode; Tunable arrays of other values give the episode of a planner configured with them
    (the guidance, the MPC and the command all follow). (Three compilations: about 90 s on
    the shared 2-core CPU: slow.)"""
    from shine_jax.planner import Planner, Tunable

    sc = scenarios.head_on_switch()
    sc = sc.replace(crowd=sc.crowd.replace(positions=sc.crowd.positions.at[0, 0].set(3.0)))
    cfg = bench.planner_config("gmpcc")
    env_config = env.EnvConfig()

    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    run = lambda planner: jax.jit(  # noqa: E731
        lambda s: env.run_episode(planner, s, dataclasses.replace(
            env_config, timeout_steps=6, plant="kinematic"), jax.random.PRNGKey(0)))(sc)
    plain = run(Planner(cfg))
    same = run(Planner(cfg, tunable=Tunable(pedestrian_margin=f32(cfg.pedestrian_margin),
                                            v_max=f32(cfg.v_max))))
    np.testing.assert_allclose(np.asarray(same.robot_pose), np.asarray(plain.robot_pose),
                               atol=1e-5)
    other_cfg = dataclasses.replace(cfg, v_max=1.1, pedestrian_margin=0.2)
    other_cfg = dataclasses.replace(
        other_cfg, mpc=dataclasses.replace(other_cfg.mpc, v_max=1.1, pedestrian_radius=0.4),
        guidance=dataclasses.replace(other_cfg.guidance, max_velocity=1.1))
    configured = run(Planner(other_cfg))
    tuned = run(Planner(cfg, tunable=Tunable(pedestrian_margin=f32(0.2), v_max=f32(1.1))))
    np.testing.assert_allclose(np.asarray(tuned.robot_pose), np.asarray(configured.robot_pose),
                               atol=1e-5)
    np.testing.assert_allclose(np.asarray(tuned.command), np.asarray(configured.command),
                               atol=1e-5)
    assert not np.allclose(np.asarray(tuned.command), np.asarray(plain.command))


# Slow (16-32 s on 2 cores, 2026-12-24; cut for CI's budget): the closed-loop derivative in CI
# is tests/test_diff.py's test_closed_loop_derivative_matches_central_differences; the new
# parameters' plumbing in CI: test_problem_speed_limit_is_the_configured_one.
@pytest.mark.slow
def test_derivative_wrt_margin_and_speed_limit_is_finite_and_nonzero():
    """The pathwise derivative of the episode objective (30 steps of LMPCC, the head-on scene
    with the pedestrian 4 m ahead) w.r.t. each new parameter, for both objectives."""
    cfg = bench.planner_config("lmpcc")
    sc = scenarios.head_on_switch()
    sc = sc.replace(crowd=sc.crowd.replace(positions=sc.crowd.positions.at[0, 0].set(4.0)))
    sc = jax.tree.map(lambda x: x[None], sc)
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    names = diff.resolve_names("pedestrian_margin,v_max", cfg)
    theta = diff.initial_theta(names, cfg, env.EnvConfig())
    f = diff.make_objective(planner_config=cfg, params=None, env_config=env.EnvConfig(),
                            diff=diff.DiffConfig(steps=30, window=0, objective="pareto"))
    grads = jax.jit(jax.grad(lambda th: f(th, sc, keys)[0]))(theta)
    for n in names:
        g = float(grads[n])
        assert np.isfinite(g) and abs(g) > 1e-6, (n, g)


def test_bad_objective_is_a_config_error():
    from shine_cli import config
    from shine_jax.overrides import ConfigError

    with pytest.raises(ConfigError, match="diff.objective"):
        config.resolve_tree(config.bench_base(), assignments=["diff.objective=fastest"])
    tree = config.resolve_tree(config.bench_base(), assignments=["diff.objective=pareto",
                                                                 "diff.steps=0"])
    assert diff.episode_steps(tree.diff, tree.env).steps == tree.env.timeout_steps


def test_paired_time_to_goal_and_verdict():
    """Hand-made held-out metrics: 10 % faster at equal success meets the target; a
    significant success loss does not, however fast."""
    from shine_lab import tune

    n = 400
    rng = np.random.default_rng(0)
    t0 = 10.0 + rng.random(n)
    before = {"success": np.ones(n, bool), "time_to_goal": t0, "avg_jerk": np.ones(n)}
    after = dict(before, time_to_goal=0.85 * t0, avg_jerk=np.full(n, 1.1))
    p = tune.paired(before, after)
    assert p["time_change"]["relative"] == pytest.approx(-0.15)
    assert p["time_change"]["interval"][1] < 0 and p["time_change"]["episodes"] == n
    assert p["jerk_change"]["relative"] == pytest.approx(0.1)
    v = tune.verdict(p)
    assert v["met"] and v["line"].startswith("MET (time to goal -10 %")
    lost = dict(after, success=np.arange(n) >= 40)  # 40 broken, none fixed
    p = tune.paired(before, lost)
    assert p["broken"] == 40 and p["mcnemar_p"] < 0.01
    assert not tune.verdict(p)["met"]
    assert tune.verdict(tune.paired(before, before))["line"].startswith("NOT MET")


@pytest.mark.slow
def test_tune_quick_with_the_pareto_objective_runs(tmp_path):
    """`shine tune --quick` with the new parameters and the pareto objective (LMPCC, tiny):
    tune.json has the paired time to goal and a verdict; the tuned values are config keys."""
    import json

    from shine_cli import config
    from shine_cli.tune import QUICK
    from shine_lab import tune

    tree = config.resolve_tree(config.bench_base(), values={
        **QUICK, "planner.kind": "lmpcc", "tune.params": "mpc.w_goal,pedestrian_margin,v_max",
        "diff.objective": "pareto", "tune.eval_episodes": 2, "env.timeout_steps": 30})
    tune.tune(tree, out=tmp_path, derived=config.DERIVED, progress=False,
              log=lambda *_: None)
    saved = json.loads((tmp_path / "tune.json").read_text())
    assert {"time_change", "time_change_censored", "jerk_change"} <= set(
        saved["paired"]["adam"])
    assert saved["verdict"]["adam"]["line"]
    v = saved["runs"]["adam"]["theta_after"]["v_max"]
    assert saved["config"]["planner"]["v_max"] == pytest.approx(v)
    assert saved["config"]["planner"]["mpc"]["v_max"] == pytest.approx(v)
