"""Tests of shine_jax.mpc: shapes, feasibility, quality against SLSQP, gradients, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.mpc_problems import compare_with_slsqp
from benchmarks.mpc_problems import random_problem as make_random_problem
from shine_jax import dynamics, mpc, prediction

CFG = mpc.MPCConfig()
N, M = CFG.horizon_steps, CFG.max_obstacles
C = CFG.n_constraints_per_stage

solve = jax.jit(lambda p: mpc.solve(p, CFG))
solve_batch = jax.jit(jax.vmap(lambda p: mpc.solve(p, CFG)))


random_problem = jax.jit(lambda key: make_random_problem(key, CFG))


def random_problems(seed, n):
    problems = [random_problem(k) for k in jax.random.split(jax.random.PRNGKey(seed), n)]
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems)


def index(tree, i):
    return jax.tree_util.tree_map(lambda a: a[i], tree)


def no_nan(tree):
    return all(not bool(jnp.any(jnp.isnan(x))) for x in jax.tree_util.tree_leaves(tree)
               if jnp.issubdtype(x.dtype, jnp.floating))


@pytest.fixture(scope="module")
def batch():
    problems = random_problems(5, 6)
    return problems, solve_batch(problems)


def test_shapes_bounds_and_command(batch):
    problems, sols = batch
    p, s = index(problems, 0), index(sols, 0)
    assert s.controls.shape == (N, 2) and s.states.shape == (N + 1, 4)
    assert s.objective.shape == s.max_violation.shape == s.iterations.shape == ()
    assert s.command.shape == (2,) and s.multipliers.shape == (N * C,)
    assert mpc.constraints(s.controls, p, CFG).shape == (N * C,)
    np.testing.assert_allclose(s.states, dynamics.rollout(p.state, s.controls, CFG.dt), atol=1e-5)
    np.testing.assert_allclose(mpc.rollout(p.state, s.controls, CFG), s.states, atol=1e-6)
    assert np.all(np.abs(sols.controls[..., 0]) <= CFG.a_max + 1e-6)
    assert np.all(np.abs(sols.controls[..., 1]) <= CFG.w_max + 1e-6)
    ok = np.asarray(sols.feasible)
    v_next = np.clip(sols.states[ok, 0, 3] + sols.controls[ok, 0, 0] * CFG.control_period,
                     CFG.v_min, CFG.v_max)
    np.testing.assert_allclose(sols.command[ok, 0], v_next, atol=1e-6)
    np.testing.assert_allclose(sols.command[ok, 1], sols.controls[ok, 0, 1], atol=1e-6)
    assert np.all(np.asarray(sols.iterations) <= CFG.outer_iterations * CFG.inner_iterations)
    assert no_nan(sols)


def test_quality_against_slsqp(batch):
    problems, sols = batch
    report = compare_with_slsqp(problems, CFG, sols, maxiter=100)
    assert report["feasible_rate"] == 1.0
    assert report["max_violation_max"] <= CFG.tolerance
    assert report["n_compared"] >= 5
    assert report["gap_max"] <= 0.02  # SLSQP from our solution improves by at most 2 %


def test_vmap_equals_loop(batch):
    problems, sols = batch
    for i in range(3):
        s = solve(index(problems, i))
        np.testing.assert_allclose(s.controls, sols.controls[i], atol=2e-3)
        np.testing.assert_allclose(s.objective, sols.objective[i], rtol=1e-4)
        assert bool(s.feasible) == bool(sols.feasible[i])


def _gradient_problem():
    state = jnp.array([0.0, 0.0, 0.0, 1.0])
    peds = prediction.constant_velocity(jnp.array([[4.0, 0.3], [6.0, -2.0]]),
                                        jnp.array([[-0.5, 0.0], [0.0, 0.6]]),
                                        steps=CFG.horizon_steps, dt=CFG.dt)
    return mpc.make_problem(state, jnp.array([8.0, 0.0]), peds, config=CFG,
                            weights=mpc.CostWeights.from_config(CFG))


def _stage_models(key, batch, dtype):
    """Random Gauss-Newton stage models shaped like the solver's (frozen controls included)."""
    from benchmarks.stage_kernels import random_stage_models

    return random_stage_models(key, batch, dtype, CFG)


def _gains(models, algebras):
    """{algebra: (feedforward, gains)} of mpc.recursions.riccati on a batch of stage models."""
    from shine_jax.mpc.recursions import riccati

    a, b, u, q, hq, lm, r, hi = models
    return {alg: jax.jit(jax.vmap(
        lambda a, b, u, q, hq, lm, alg=alg: riccati(a, b, u, q, hq, lm, r, hi,
                                                    algebra=alg)))(a, b, u, q, hq, lm)
        for alg in algebras}


@pytest.mark.parametrize("dtype, rtol", [
    (jnp.float32, 2e-4),
    # float64: slow, out of CI (6 s); the float32 case is its CI stand-in
    pytest.param(jnp.float64, 1e-10, marks=pytest.mark.slow)])
def test_scalar_stage_algebra_equals_the_matrix_one(dtype, rtol):
    """mpc.riccati's two algebras: the same Riccati gains and line-search rollouts (up to the
    order of sums), frozen controls included (their feedforward and gains exactly zero)."""
    from shine_jax.mpc.riccati import forward

    with jax.enable_x64(dtype == jnp.float64):
        models = _stage_models(jax.random.PRNGKey(3), 64, dtype)
        a, b, u, q, hq, lm, r, hi = models
        out = _gains(models, ("matrix", "scalar"))
        (k_m, g_m), (k_s, g_s) = out["matrix"], out["scalar"]
        assert k_s.shape == (64, N, 2) and g_s.shape == (64, N, 2, 4)
        np.testing.assert_array_equal(k_m == 0, k_s == 0)  # the frozen controls
        assert int(jnp.sum(k_m == 0)) > 0
        scale_k, scale_g = float(jnp.max(jnp.abs(k_m))), float(jnp.max(jnp.abs(g_m)))
        np.testing.assert_allclose(k_s, k_m, rtol=rtol, atol=rtol * scale_k)
        np.testing.assert_allclose(g_s, g_m, rtol=rtol, atol=rtol * scale_g)
        states = jax.vmap(lambda x0, uu: dynamics.rollout(x0, uu, CFG.dt))(
            jnp.zeros((64, 4), dtype).at[:, 3].set(1.0), u)
        roll = {alg: jax.jit(jax.vmap(lambda s, uu, k, g, alg=alg: forward(
            jnp.asarray(0.5, dtype), s, uu, k, g, hi, CFG.dt, algebra=alg)))(states, u, k_m, g_m)
            for alg in ("matrix", "scalar")}
        for x_m, x_s in zip(roll["matrix"], roll["scalar"], strict=True):
            np.testing.assert_allclose(x_s, x_m, rtol=rtol, atol=rtol)
        assert bool(jnp.all(jnp.abs(roll["scalar"][1]) <= hi))  # clipped to the box


def test_scalar_stage_algebra_solves_the_same_problems(batch):
    """The whole solve in the scalar algebra: the same feasibility and iterations on the
    fixture's problems, objectives within rounding."""
    problems, sols = batch
    scalar = mpc.MPCConfig(stage_algebra="scalar")
    again = jax.jit(jax.vmap(lambda p: mpc.solve(p, scalar)))(problems)
    np.testing.assert_array_equal(again.feasible, sols.feasible)
    np.testing.assert_allclose(again.objective, sols.objective, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(again.command, sols.command, atol=1e-3)


def test_stage_kernels_equal_the_scalar_algebra():
    """mpc.stage_kernels (here in Pallas's interpreter): the scalar algebra's gains and
    rollouts, frozen controls included, for a batch that is not a multiple of the kernel's
    lanes, nested vmaps (problems x step sizes, what the line search runs) and one problem."""
    from shine_jax.mpc.recursions import forward, riccati

    models = _stage_models(jax.random.PRNGKey(5), 37, jnp.float32)
    a, b, u, q, hq, lm, r, hi = models
    out = _gains(models, ("scalar", "kernel"))
    (k_s, g_s), (k_k, g_k) = out["scalar"], out["kernel"]
    assert k_k.shape == (37, N, 2) and g_k.shape == (37, N, 2, 4)
    np.testing.assert_array_equal(k_k == 0, k_s == 0)
    np.testing.assert_allclose(k_k, k_s, rtol=1e-5, atol=1e-5 * float(jnp.max(jnp.abs(k_s))))
    np.testing.assert_allclose(g_k, g_s, rtol=1e-5, atol=1e-5 * float(jnp.max(jnp.abs(g_s))))
    one = riccati(a[3], b[3], u[3], q[3], hq[3], lm[3], r, hi, algebra="kernel")
    np.testing.assert_allclose(one[0], k_s[3], rtol=1e-5, atol=1e-6)
    states = jax.vmap(lambda x0, uu: dynamics.rollout(x0, uu, CFG.dt))(
        jnp.zeros((37, 4)).at[:, 3].set(1.0), u)
    alphas = jnp.array([1.0, 0.25, 0.01])
    roll = {alg: jax.jit(jax.vmap(lambda s, uu, k, g, alg=alg: jax.vmap(
        lambda al: forward(al, s, uu, k, g, hi, CFG.dt, algebra=alg))(alphas)))(
            states, u, k_s, g_s) for alg in ("scalar", "kernel")}
    for x_s, x_k in zip(roll["scalar"], roll["kernel"], strict=True):
        assert x_k.shape == x_s.shape and x_k.shape[:2] == (37, 3)
        np.testing.assert_allclose(x_k, x_s, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="kernel"):
        mpc.MPCConfig(stage_algebra="kernel", derivative="unrolled")


def test_stage_kernels_solve_the_same_problems(batch):
    """The whole solve with the kernels (interpreted here): the fixture's feasibility and
    commands."""
    problems, sols = batch
    kernel = mpc.MPCConfig(stage_algebra="kernel", schedule="fixed")
    again = jax.jit(jax.vmap(lambda p: mpc.solve(p, kernel)))(problems)
    np.testing.assert_array_equal(again.feasible, sols.feasible)
    np.testing.assert_allclose(again.command, sols.command, atol=1e-3)


def test_fixed_schedule_gives_the_adaptive_solutions(batch):
    problems, sols = batch
    fixed = mpc.MPCConfig(schedule="fixed", stage_unroll=2)
    again = jax.jit(jax.vmap(lambda p: mpc.solve(p, fixed)))(problems)
    np.testing.assert_array_equal(again.iterations, sols.iterations)
    np.testing.assert_array_equal(again.feasible, sols.feasible)
    np.testing.assert_allclose(again.objective, sols.objective, rtol=1e-3, atol=1e-3)
    with pytest.raises(ValueError, match="schedule"):
        mpc.MPCConfig(schedule="fast")


def test_gradient_matches_finite_differences():
    """d J* / d (w_a, w_goal, pedestrian x, pedestrian y) by the envelope theorem vs central FD."""
    cfg = mpc.MPCConfig(early_stop_rtol=1e-7, outer_iterations=20)
    p0 = _gradient_problem()

    def value(theta, init):
        w = p0.weights.replace(w_a=theta[0], w_goal=theta[1])
        obst = p0.obstacles.at[0].add(theta[2:])
        return mpc.solve(p0.replace(weights=w, obstacles=obst), cfg, init,
                         multi_start=False).objective

    theta = jnp.array([0.1, 2.0, 0.0, 0.0])
    sol = solve(p0)
    assert float(jnp.max(sol.multipliers)) > 0.1  # a collision constraint is active
    value_and_grad = jax.jit(jax.value_and_grad(value))  # one compile for both
    grad = np.asarray(value_and_grad(theta, sol.controls)[1])
    assert np.all(np.isfinite(grad))
    h = 1e-2
    fd = np.array([(float(value_and_grad(theta + h * e, sol.controls)[0])
                    - float(value_and_grad(theta - h * e, sol.controls)[0])) / (2 * h)
                   for e in np.eye(4)])
    np.testing.assert_allclose(grad, fd, rtol=0.05)


def _problem(state, goal, positions, velocities):
    peds = prediction.constant_velocity(jnp.asarray(positions, jnp.float32).reshape(-1, 2),
                                        jnp.asarray(velocities, jnp.float32).reshape(-1, 2),
                                        steps=CFG.horizon_steps, dt=CFG.dt)
    return mpc.make_problem(jnp.asarray(state, jnp.float32), jnp.asarray(goal, jnp.float32),
                            peds, config=CFG)


@pytest.mark.parametrize("name, problem, feasible", [
    ("no pedestrians", _problem([0, 0, 0, 1.0], [8, 0], np.zeros((0, 2)), np.zeros((0, 2))), True),
    ("at the goal", _problem([2, 1, 0.3, 0.0], [2, 1], [[4, 2]], [[0, -0.5]]), True),
    ("at the goal, moving", _problem([2, 1, 0.3, 1.2], [2, 1], [[6, 6]], [[0, 0]]), True),
    ("zero initial speed", _problem([0, 0, 0, 0.0], [8, 3], [[4, 1.5]], [[-1, 0]]), True),
    ("pedestrian on the robot", _problem([0, 0, 0, 1.0], [8, 0], [[0.1, 0]], [[0, 0]]), False),
    ("pedestrian exactly on it", _problem([0, 0, 0, 1.0], [8, 0], [[0, 0]], [[1, 0]]), False),
])
def test_edge_cases(name, problem, feasible):
    s = solve(problem)
    assert no_nan(s), name
    assert bool(s.feasible) == feasible and bool(s.fallback) == (not feasible), name
    if feasible:
        assert float(s.max_violation) <= CFG.tolerance
    else:  # brake: v - 3 m/s^2 * 0.05 s, omega = 0
        np.testing.assert_allclose(s.command, [1.0 - 0.15, 0.0], atol=1e-6)
    if name == "no pedestrians":
        assert not bool(jnp.any(problem.obstacle_mask))
        assert float(s.states[-1, 0]) > 6.0  # drives to the goal
    if name == "at the goal":
        np.testing.assert_allclose(s.command, [0.0, 0.0], atol=1e-3)
        assert float(jnp.max(jnp.abs(s.states[:, :2] - problem.goal))) < 0.02


def test_nearest_obstacles_and_padding():
    state = jnp.array([0.0, 0.0, 0.0, 0.0])
    pos = jnp.stack([jnp.arange(20.0) + 1.0, jnp.zeros(20)], -1)[::-1]  # farthest first
    peds = prediction.constant_velocity(pos, jnp.zeros((20, 2)), steps=CFG.horizon_steps,
                                        dt=CFG.dt)
    p = mpc.make_problem(state, jnp.array([5.0, 0.0]), peds, config=CFG)
    assert p.obstacles.shape == (M, N + 1, 2) and bool(jnp.all(p.obstacle_mask))
    np.testing.assert_allclose(np.sort(p.obstacles[:, 0, 0]), np.arange(1.0, 13.0))
    few = mpc.make_problem(state, jnp.array([5.0, 0.0]), peds[:3], config=CFG)
    assert int(few.obstacle_mask.sum()) == 3
    c = mpc.constraints(jnp.zeros((N, 2)), few, CFG).reshape(N, C)
    np.testing.assert_allclose(c[:, :M][:, ~np.asarray(few.obstacle_mask)], -1.0)


def test_shift_and_warm_start():
    u = jnp.stack([jnp.arange(N, dtype=jnp.float32), -jnp.arange(N, dtype=jnp.float32)], -1)
    np.testing.assert_allclose(mpc.shift(u, CFG, periods=4), jnp.concatenate([u[1:], u[-1:]]))
    s = mpc.shift(u, CFG)  # a quarter stage: time-average of the old controls
    np.testing.assert_allclose(s[:-1, 0], np.arange(N - 1) + 0.25, atol=1e-6)
    np.testing.assert_allclose(s[-1], u[-1])
    # Warm start from a smooth path: the rollout follows it.
    state = jnp.array([0.0, 0.0, 0.0, 1.0])
    t = CFG.dt * jnp.arange(N + 1)
    path = jnp.stack([1.2 * t, 0.6 * jnp.sin(0.5 * t)], -1)
    states = mpc.rollout(state, mpc.warm_start_from_path(state, path, CFG), CFG)
    assert float(jnp.max(jnp.linalg.norm(states[:, :2] - path, axis=-1))) < 0.15


def test_plane_mask_off_drops_the_half_planes():
    """plane_mask all False: the half-planes drop out (the same solution as without them)."""
    cfg = mpc.MPCConfig(half_planes=True)
    state = jnp.array([0.0, 0.0, 0.0, 1.0])
    goal = jnp.array([8.0, 0.0])
    peds = prediction.constant_velocity(jnp.array([[4.0, 0.3]]), jnp.zeros((1, 2)),
                                        steps=cfg.horizon_steps, dt=cfg.dt)
    p = mpc.make_problem(state, goal, peds, config=cfg)
    straight = mpc.straight_reference(state, goal, cfg)
    bump = jnp.sin(jnp.pi * jnp.clip(straight[:, 0] / 8.0, 0, 1))[:, None] * jnp.array([0.0, 1.2])
    free = p.replace(reference=straight + bump, plane_mask=jnp.zeros((cfg.max_obstacles,), bool))
    a = jax.jit(lambda q: mpc.solve(q, cfg, multi_start=False))(free)
    b = jax.jit(lambda q: mpc.solve(q, mpc.MPCConfig(), multi_start=False))(
        free.replace(plane_mask=None))
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-5)


@pytest.mark.slow
def test_closed_loop_in_scan():
    """solve inside lax.scan (no host callbacks): 10 control periods, shifted warm starts."""
    p = _problem([0, 0, 0, 0.5], [8, 0], [[4, 0.2]], [[0, 0]])

    def step(carry, _):
        state, u = carry
        prob = p.replace(state=state)
        s = mpc.solve(prob, CFG, mpc.shift(u, CFG))
        v, w = s.command
        x = dynamics.rk4_step(state, jnp.stack([(v - state[3]) / CFG.control_period, w]),
                              CFG.control_period)
        return (x, s.controls), s.feasible

    (x, _), feas = jax.jit(lambda: jax.lax.scan(step, (p.state, jnp.zeros((N, 2))), None,
                                                length=10))()
    assert bool(jnp.all(feas)) and float(x[0]) > 0.3


def test_failure_command_least_violation():
    # A pedestrian walking at the robot from 1.5 m: no plan with v >= 0 keeps 0.55 m (the
    # problem is infeasible), but dodging sideways violates less than braking does.
    problem = _problem([0, 0, 0, 1.0], [8, 0], [[1.5, 0.2]], [[-1.4, 0.0]])
    lv = mpc.MPCConfig(on_failure="least_violation")
    brake_sol = solve(problem)
    sol = jax.jit(lambda p: mpc.solve(p, lv))(problem)
    assert not bool(sol.feasible) and bool(sol.fallback) and no_nan(sol)
    np.testing.assert_allclose(brake_sol.command, [0.85, 0.0], atol=1e-6)
    plan = jnp.stack([jnp.clip(1.0 + sol.controls[0, 0] * lv.control_period, 0.0, lv.v_max),
                      sol.controls[0, 1]])
    g = mpc.constraints(sol.controls, problem, lv).reshape(N, C)[:lv.failure_stages].max()
    g_brake = mpc.constraints(mpc.brake_controls(problem.state, lv), problem,
                              lv).reshape(N, C)[:lv.failure_stages].max()
    assert float(g) < float(g_brake)
    np.testing.assert_allclose(sol.command, plan, atol=1e-6)
    assert abs(float(sol.command[1])) > 0.5  # it turns away instead of braking straight on
    # feasible problems are untouched by the option
    easy = _problem([0, 0, 0, 1.0], [8, 0], np.zeros((0, 2)), np.zeros((0, 2)))
    np.testing.assert_allclose(jax.jit(lambda p: mpc.solve(p, lv))(easy).command,
                               solve(easy).command, atol=1e-6)
    with pytest.raises(ValueError, match="on_failure"):
        mpc.MPCConfig(on_failure="swerve")
    with pytest.raises(ValueError, match="failure_stages"):
        mpc.MPCConfig(failure_stages=0)


@pytest.mark.parametrize("field, valid", [("schedule", mpc.SCHEDULES),
                                          ("on_failure", mpc.ON_FAILURE),
                                          ("penalty_update", mpc.PENALTY_UPDATES),
                                          ("stage_algebra", mpc.STAGE_ALGEBRAS)])
def test_unknown_string_options_are_rejected(field, valid):
    for value in valid:
        mpc.MPCConfig(**{field: value})
    with pytest.raises(ValueError, match=f"MPCConfig.{field} 'nope'") as err:
        mpc.MPCConfig(**{field: "nope"})
    assert str(valid) in str(err.value) and "\n" not in str(err.value)
