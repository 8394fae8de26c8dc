"""Random crowd problems for the MPC's tests and benchmarks, and the quality check of
``shine_jax.mpc.solve`` against a general NLP solver (scipy SLSQP)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax.mpc import (
    MPCConfig,
    Problem,
    Solution,
    brake_controls,
    constraints,
    make_problem,
    objective,
    rollout,
    solve,
)
from shine_jax.mpc.config import NORM_EPS
from shine_jax.numerics import cast_floats, smooth_norm
from shine_jax.prediction import constant_velocity


def random_problem(key: jax.Array, config: MPCConfig = MPCConfig(), *,
                   n_pedestrians: int = 12, min_start_distance: float = 1.2,
                   brake_safe: bool = True, tries: int = 8) -> Problem:
    """A random crowd problem (for tests and benchmarks).

    Robot at the origin with heading in [-0.5, 0.5] rad and speed in [0, v_max], goal 6-12 m ahead
    (bearing within 0.4 rad); pedestrians in a 16 x 8 m area at least min_start_distance from the
    robot, walking at constant velocity (0.5-1.6 m/s, any direction). The reference is the straight
    line to the goal. With brake_safe, every pedestrian is drawn (up to ``tries`` times, else
    masked) so that its prediction keeps 0.05 m more than the clearance from the robot braking at
    a_max: the problem then has a feasible solution (the brake), i.e. collisions are avoidable.
    """
    ks = jax.random.split(key, 7)
    speed0 = jax.random.uniform(ks[0], (), minval=0.0, maxval=config.v_max)
    psi0 = jax.random.uniform(ks[1], (), minval=-0.5, maxval=0.5)
    state = jnp.stack([0.0, 0.0, psi0, speed0])
    goal_dist = jax.random.uniform(ks[2], (), minval=6.0, maxval=12.0)
    goal_ang = jax.random.uniform(ks[3], (), minval=-0.4, maxval=0.4)
    goal = goal_dist * jnp.stack([jnp.cos(goal_ang), jnp.sin(goal_ang)])
    shape = (tries, n_pedestrians)
    pos = jax.random.uniform(ks[4], shape + (2,), minval=jnp.array([-2.0, -4.0]),
                             maxval=jnp.array([14.0, 4.0]))
    r = smooth_norm(pos, NORM_EPS)
    pos = jnp.where((r < min_start_distance)[..., None],
                    pos / r[..., None] * min_start_distance, pos)
    heading = jax.random.uniform(ks[5], shape, minval=-jnp.pi, maxval=jnp.pi)
    speed = jax.random.uniform(ks[6], shape, minval=0.5, maxval=1.6)
    vel = speed[..., None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    paths = jax.vmap(lambda p, v: constant_velocity(p, v, steps=config.horizon_steps,
                                                    dt=config.dt))(pos, vel)  # (T, P, N+1, 2)
    mask = jnp.ones((n_pedestrians,), bool)
    if brake_safe:
        brake = rollout(state, brake_controls(state, config), config)[1:, :2]
        gap = jnp.min(smooth_norm(paths[:, :, 1:] - brake, NORM_EPS), -1)
        ok = gap >= config.pedestrian_radius + config.robot_radius + 0.05  # (T, P)
        first = jnp.argmax(ok, 0)
        paths = jnp.take_along_axis(paths, first[None, :, None, None], 0)[0]
        mask = jnp.any(ok, 0)
    else:
        paths = paths[0]
    return make_problem(state, goal, paths, config=config, mask=mask)


def compare_with_slsqp(problems: Problem, config: MPCConfig = MPCConfig(),
                       solutions: Solution | None = None, *, maxiter: int = 200,
                       feasibility_tol: float = 1e-6) -> dict:
    """Quality of ``solve`` against scipy's SLSQP (float64) started from our solution.

    problems: a batch (leading axis) of Problem; solutions: their ``solve`` results (computed in
    one vmapped call if None). SLSQP minimises the same ``objective`` subject to the same
    ``constraints`` and input bounds, with jax (float64) gradients and constraint Jacobians. The gap
    (J_ours - J_slsqp) / |J_ours| is taken where both are feasible (SLSQP within feasibility_tol);
    a positive gap means SLSQP improved on us. Returns rates, gap statistics and iteration counts.
    Needs scipy (a dev dependency); runs on the host, one problem at a time.
    """
    import time

    from scipy.optimize import minimize

    if solutions is None:
        solutions = jax.jit(jax.vmap(lambda p: solve(p, config)))(problems)
    n = problems.state.shape[0]
    shape = (config.horizon_steps, 2)
    bounds = [(-config.a_max, config.a_max), (-config.w_max, config.w_max)] * shape[0]
    gaps, iters, feasible, seconds = [], [], [], []
    enable_x64 = (jax.enable_x64 if hasattr(jax, "enable_x64")
                  else jax.experimental.enable_x64)  # older jax
    with enable_x64(True):
        fun = jax.jit(lambda u, p: objective(u.reshape(shape), p, config))
        grad = jax.jit(jax.grad(lambda u, p: objective(u.reshape(shape), p, config)))
        cons = jax.jit(lambda u, p: -constraints(u.reshape(shape), p, config))  # SLSQP: >= 0
        jac = jax.jit(jax.jacfwd(lambda u, p: -constraints(u.reshape(shape), p, config)))
        for i in range(n):
            p = cast_floats(jax.tree_util.tree_map(lambda a, i=i: a[i], problems), jnp.float64)
            u0 = np.asarray(solutions.controls[i], np.float64).reshape(-1)
            j_ours = float(fun(u0, p))
            t0 = time.perf_counter()
            res = minimize(
                lambda u, p=p: float(fun(u, p)), u0, jac=lambda u, p=p: np.asarray(grad(u, p)),
                method="SLSQP", bounds=bounds, options={"maxiter": maxiter, "ftol": 1e-10},
                constraints=[{"type": "ineq", "fun": lambda u, p=p: np.asarray(cons(u, p)),
                              "jac": lambda u, p=p: np.asarray(jac(u, p))}])
            seconds.append(time.perf_counter() - t0)
            ok = float(np.max(-np.asarray(cons(res.x, p)))) <= feasibility_tol
            feasible.append(ok)
            iters.append(int(res.nit))
            if ok and bool(solutions.feasible[i]):
                gaps.append((j_ours - float(res.fun)) / max(abs(j_ours), 1e-9))
    gaps = np.asarray(gaps)
    stat = lambda f: float(f(gaps)) if gaps.size else float("nan")
    its = np.asarray(solutions.iterations)
    return {
        "n_problems": int(n),
        "feasible_rate": float(np.mean(np.asarray(solutions.feasible))),
        "max_violation_max": float(np.max(np.asarray(solutions.max_violation))),
        "iterations_mean": float(its.mean()),
        "iterations_p99": float(np.percentile(its, 99)),
        "iterations_max": int(its.max()),
        "slsqp_feasible_rate": float(np.mean(feasible)),
        "n_compared": int(gaps.size),
        "gap_median": stat(np.median),
        "gap_p95": stat(lambda g: np.percentile(g, 95)),
        "gap_max": stat(np.max),
        "frac_gap_le_2pct": stat(lambda g: np.mean(g <= 0.02)),
        "slsqp_iterations_mean": float(np.mean(iters)),
        "slsqp_seconds_mean": float(np.mean(seconds)),
    }
