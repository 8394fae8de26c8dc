"""Any number of pedestrians (M >= 0) at every entry point: the MPC fits them to its constraint
slots (padding, or keeping the most relevant), the planner step runs for any count, and wrong
shapes give a one-line ValueError at trace time (issue 27, item 1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.mpc_problems import random_problem
from shine_jax import guidance, homology, mpc, prediction
from shine_jax import planner as pl

N = 10
CFG = mpc.MPCConfig(horizon_steps=N)
CAP = CFG.max_obstacles
C = CFG.n_constraints_per_stage
STATE = jnp.array([0.0, 0.0, 0.0, 1.0])
GOAL = jnp.array([6.0, 0.0])

solve = jax.jit(lambda p: mpc.solve(p, CFG))  # retraces per pedestrian count


def problem(positions, velocities=None, config=CFG, **kw):
    """A Problem built by hand (no make_problem) from positions (M, 2) m, velocities (M, 2)."""
    pos = jnp.asarray(positions, jnp.float32).reshape(-1, 2)
    vel = jnp.zeros_like(pos) if velocities is None else jnp.asarray(velocities, jnp.float32)
    m = pos.shape[0]
    return mpc.Problem(STATE, GOAL, mpc.straight_reference(STATE, GOAL, config),
                       prediction.constant_velocity(pos, vel, steps=config.horizon_steps,
                                                    dt=config.dt), jnp.full((m,), 0.3),
                       jnp.ones((m,), bool), **kw)


def far_crowd(m):
    """m static pedestrians 5-6 m beside the straight line (easy: they never interfere)."""
    x = np.linspace(-2.0, 12.0, m)
    y = np.where(np.arange(m) % 2 == 0, 5.0, -6.0)
    return np.stack([x, y], -1)


@pytest.mark.parametrize("m", [0, 1, 5, 13, 20])
def test_solve_any_count(m):
    p = problem(far_crowd(m))
    s = solve(p)
    assert s.controls.shape == (N, 2) and bool(jnp.all(jnp.isfinite(s.controls)))
    assert s.multipliers.shape == (N * C,)
    assert mpc.constraints(s.controls, p, CFG).shape == (N * C,)
    assert bool(s.feasible) and not bool(s.fallback)
    assert float(s.states[-1, 0]) > 2.0  # drives toward the goal
    free = solve(problem(np.zeros((0, 2))))  # the pedestrians are far: as in free space
    np.testing.assert_allclose(s.controls, free.controls, atol=1e-3)


def test_fit_pads_and_keeps_the_most_relevant():
    few = mpc.fit_obstacles(problem(far_crowd(3)), CFG)
    assert few.obstacles.shape == (CAP, N + 1, 2)
    np.testing.assert_array_equal(few.obstacle_mask, np.arange(CAP) < 3)
    exact = problem(far_crowd(CAP))
    assert mpc.fit_obstacles(exact, CFG) is exact  # the capacity's path is untouched
    # Capacity 1: a pedestrian 3 m behind the robot (nearest now) loses to one 4.5 m away that
    # walks onto the reference (the stage-matched gap to the reference over the horizon counts).
    one = mpc.MPCConfig(horizon_steps=N, max_obstacles=1)
    p = problem([[-3.0, 0.0], [4.0, -2.0]], [[0.0, 0.0], [0.0, 1.0]], config=one)
    kept = mpc.fit_obstacles(p, one)
    np.testing.assert_allclose(kept.obstacles[0, 0], [4.0, -2.0])
    # Masked pedestrians never displace real ones; plane_mask follows its pedestrians.
    q = p.replace(obstacle_mask=jnp.array([True, False]), plane_mask=jnp.array([False, True]))
    kept = mpc.fit_obstacles(q, one)
    np.testing.assert_allclose(kept.obstacles[0, 0], [-3.0, 0.0])
    assert not bool(kept.plane_mask[0])


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# capacity in CI: the any-count
# tests of this file.
@pytest.mark.slow
def test_beyond_capacity_a_far_pedestrian_is_dropped_and_a_near_one_kept():
    cap3 = mpc.MPCConfig(horizon_steps=N, max_obstacles=3)
    solve3 = jax.jit(lambda p: mpc.solve(p, cap3))
    blocking = [[2.5, 0.1]]  # on the straight line ahead: the solution must go round it
    side = [[1.0, 2.0], [3.0, -2.2]]
    base = solve3(problem(blocking + side, config=cap3))
    far = [[-8.0, 8.0], [14.0, -9.0], [9.0, 10.0]]  # beyond the capacity and irrelevant
    more = problem(far + side + blocking, config=cap3)  # the near one listed last
    s = solve3(more)
    np.testing.assert_allclose(s.controls, base.controls, atol=1e-4)
    assert bool(s.feasible)
    gap = jnp.min(jnp.linalg.norm(s.states[:, :2] - jnp.asarray(blocking[0]), axis=-1))
    assert float(gap) >= 0.3 + cap3.robot_radius - CFG.tolerance  # the near one was kept
    kept = np.asarray(mpc.fit_obstacles(more, cap3).obstacles[:, 0])
    assert any(np.allclose(k, blocking[0]) for k in kept)


# The current code's outputs on a fixed 12-pedestrian problem (default config), recorded before
# any pedestrian count was accepted: the capacity's path must not change.
FIXTURE_COMMAND = [0.667491614818573, -1.100000023841858]
FIXTURE_OBJECTIVE = 275.2466735839844
FIXTURE_CONTROLS = [[2.0, -1.100000023841858], [2.0, -0.9299771785736084],
                    [0.6523726582527161, -0.3708893954753876]]


def test_twelve_pedestrians_unchanged():
    cfg = mpc.MPCConfig()
    p = jax.jit(lambda key: random_problem(key, cfg))(jax.random.PRNGKey(11))
    assert p.obstacles.shape[0] == cfg.max_obstacles == 12
    assert mpc.fit_obstacles(p, cfg) is p
    s = jax.jit(lambda q: mpc.solve(q, cfg))(p)
    assert bool(s.feasible) and int(s.iterations) == 9
    np.testing.assert_allclose(s.command, FIXTURE_COMMAND, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(s.objective, FIXTURE_OBJECTIVE, rtol=1e-6)
    np.testing.assert_allclose(s.controls[:3], FIXTURE_CONTROLS, rtol=1e-6, atol=1e-7)


def test_make_problem_any_count():
    for m in (0, 1, 20):
        peds = prediction.constant_velocity(jnp.asarray(far_crowd(m), jnp.float32),
                                            jnp.zeros((m, 2)), steps=N, dt=CFG.dt)
        p = mpc.make_problem(STATE, GOAL, peds, config=CFG)
        assert p.obstacles.shape == (CAP, N + 1, 2)
        assert int(p.obstacle_mask.sum()) == min(m, CAP)


@pytest.mark.parametrize("field, value, expected", [
    ("obstacles", jnp.zeros((4, N, 2)), r"\(M, N\+1, 2\) = \(M, 11, 2\)"),
    ("obstacles", jnp.zeros((N + 1, 2)), r"\(M, N\+1, 2\)"),
    ("obstacle_radii", jnp.zeros((3,)), r"obstacle_radii must have shape \(M,\) = \(4,\)"),
    ("obstacle_mask", jnp.ones((5,), bool), r"obstacle_mask must have shape \(M,\) = \(4,\)"),
    ("plane_mask", jnp.ones((2,), bool), r"plane_mask must have shape \(M,\) = \(4,\)"),
    ("reference", jnp.zeros((N, 2)), r"reference must have shape \(N\+1, 2\) = \(11, 2\)"),
    ("state", jnp.zeros((3,)), r"state must have shape \(4,\)"),
])
def test_shape_errors_at_trace_time(field, value, expected):
    bad = problem(far_crowd(4)).replace(**{field: value})
    for fn in (solve, jax.jit(lambda p: mpc.constraints(jnp.zeros((N, 2)), p, CFG))):
        with pytest.raises(ValueError, match=expected) as err:
            fn(bad)
        assert "\n" not in str(err.value)


def test_other_shape_errors():
    p = problem(far_crowd(4))
    with pytest.raises(ValueError, match=r"init_controls must have shape \(N, 2\) = \(10, 2\)"):
        mpc.solve(p, CFG, jnp.zeros((N + 1, 2)))
    with pytest.raises(ValueError, match=r"positions must have shape \(P, N\+1, 2\)"):
        mpc.make_problem(STATE, GOAL, jnp.zeros((4, N, 2)), config=CFG)
    with pytest.raises(ValueError, match=r"radii must have shape \(P,\) = \(4,\)"):
        mpc.make_problem(STATE, GOAL, p.obstacles, config=CFG, radii=jnp.zeros(3))


def test_homology_any_count():
    path = mpc.straight_reference(STATE, GOAL, CFG)
    for m in (0, 1, 20):
        obst = prediction.constant_velocity(jnp.asarray(far_crowd(m), jnp.float32),
                                            jnp.zeros((m, 2)), steps=N, dt=CFG.dt)
        assert homology.h_signature(path, obst).shape == (m,)


# gmpcc slow (14 s on 2 cores, 2026-12-24; cut for CI's budget): the guidance at any count in CI
# is this file's guidance tests, the step at any count lmpcc's.
@pytest.mark.parametrize("kind", ["lmpcc", pytest.param("gmpcc", marks=pytest.mark.slow)])
def test_planner_step_any_count(kind):
    gcfg = guidance.GuidanceConfig(n_samples=16, horizon_steps=N)
    planner = pl.Planner(pl.PlannerConfig(kind=kind, guidance=gcfg, mpc=CFG,
                                          unguided_backup=False))
    step = jax.jit(planner.step)
    rng = np.random.default_rng(0)
    # one compile per count: lmpcc at none and beyond capacity, gmpcc (the guidance compile)
    # beyond capacity only (a few pedestrians: tests/test_planner.py; guidance with none:
    # test_fuzz_subset[shine])
    for p in (0, 20) if kind == "lmpcc" else (20,):
        obs = pl.Observation(
            robot_pose=jnp.array([0.0, 0.0, 0.1]), robot_velocity=jnp.array([1.0, 0.0]),
            goal=jnp.array([25.0, 0.0]),
            pedestrian_positions=jnp.asarray(rng.uniform([2, -6], [12, 6], (p, 2)), jnp.float32),
            pedestrian_velocities=jnp.asarray(rng.normal(0, 0.5, (p, 2)), jnp.float32),
            pedestrian_mask=jnp.ones((p,), bool))
        state = planner.init(obs)
        command, state, info = step(state, obs)
        assert command.shape == (2,) and bool(jnp.all(jnp.isfinite(command))), (kind, p)
        assert info.h.shape == (p,) and state.previous_h.shape == (p,)
        assert bool(jnp.all(jnp.isfinite(info.plan)))
        if kind == "gmpcc":
            assert int(info.n_classes) >= 1, p
        command, _, _ = step(state, obs)  # the state round-trips
        assert bool(jnp.all(jnp.isfinite(command)))


def test_planner_shape_errors():
    planner = pl.Planner(pl.PlannerConfig(kind="lmpcc"))
    z = lambda *shape: jnp.zeros(shape)
    obs = pl.Observation(robot_pose=z(3), robot_velocity=z(2), goal=z(2),
                         pedestrian_positions=z(4, 2), pedestrian_velocities=z(4, 2),
                         pedestrian_mask=jnp.ones((3,), bool))
    with pytest.raises(ValueError, match=r"pedestrian_mask must have shape \(4,\)"):
        planner.init(obs)
    with pytest.raises(ValueError, match=r"pedestrian_positions must have shape \(P, 2\)"):
        planner.init(obs.replace(pedestrian_positions=z(4, 3)))
    good = obs.replace(pedestrian_mask=jnp.ones((4,), bool))
    state = planner.init(good)
    with pytest.raises(ValueError, match="made for 4 pedestrians, the observation has P = 6"):
        jax.jit(planner.step)(state, good.replace(pedestrian_positions=z(6, 2),
                                                  pedestrian_velocities=z(6, 2),
                                                  pedestrian_mask=jnp.ones((6,), bool)))
