"""The solver: augmented Lagrangian around an iLQR inner loop (Riccati recursion with
Levenberg-Marquardt damping, projected Newton on the input box, backtracking line searches; the
two stage recursions in mpc.recursions), the command on failure, and ``solve`` (with
envelope-theorem gradients of the objective)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from shine_jax import dynamics
from shine_jax.mpc import recursions
from shine_jax.mpc.building import fit_obstacles, shape_error
from shine_jax.mpc.config import MPCConfig, Problem, Solution
from shine_jax.mpc.implicit import differentiable_controls
from shine_jax.mpc.problem import (
    constraint_values,
    constraints,
    control_cost,
    objective,
    rollout,
    solver_context,
    speed_limit,
    stage_model_full,
    state_cost,
)
from shine_jax.mpc.warm_start import (
    brake_controls,
    clip_controls,
    initial_guess,
    warm_start_from_path,
)

_ALPHAS = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)  # backtracking line-search step sizes


def _al_penalty(c, lam, mu):
    """PHR augmented-Lagrangian term for c <= 0, summed over the last axis:
    (max(0, lam + mu c)^2 - lam^2) / (2 mu), written without cancellation (lam can be large)."""
    on = lam + mu * c > 0.0
    return jnp.sum(jnp.where(on, lam * c + 0.5 * mu * c * c, -0.5 * lam * lam / mu), -1)


def merit(states, u, lam, mu, ctx, config: MPCConfig):
    """The augmented-Lagrangian merit of states (N+1, 4) and controls (N, 2): stage costs and
    PHR penalties of stages 1..N (multipliers lam, penalties mu: (N, C)) plus the control
    cost; ctx: problem.solver_context with the solver's margin."""
    x = states[1:]
    per_stage = state_cost(x, ctx.stages, ctx) + _al_penalty(
        constraint_values(x, ctx.stages, ctx, config), lam, mu)
    return jnp.sum(per_stage) + control_cost(u, ctx.weights)


def _al_solve(u0, problem: Problem, config: MPCConfig):
    """Augmented Lagrangian; inner steps: box-projected Gauss-Newton by a Riccati recursion.

    Returns (controls, multipliers (N, C), Gauss-Newton iterations)."""
    dtype = u0.dtype
    dt = config.dt
    ctx = solver_context(problem, config, config.safety_margin)
    st = ctx.stages
    w = ctx.weights
    hi = jnp.array([config.a_max, config.w_max], dtype)
    r_diag = jnp.stack([2.0 * w.w_a, 2.0 * w.w_omega]).astype(dtype)
    alphas = jnp.asarray(_ALPHAS, dtype)
    margins = jnp.full((config.n_constraints_per_stage,), config.safety_margin, dtype)
    margins = margins.at[-2].set(0.0)  # v_min carries no margin
    step_jac = jax.vmap(jax.jacfwd(lambda x, u: dynamics.rk4_step(x, u, dt), (0, 1)))

    def merit_of(states, u, lam, mu):
        return merit(states, u, lam, mu, ctx, config)

    def forward(alpha, states, u, k, gain):
        return recursions.forward(alpha, states, u, k, gain, hi, dt, algebra=config.stage_algebra,
                               unroll=config.stage_unroll)

    def line_search_sequential(states, u, m0, k, gain, lam, mu):
        def try_alpha(c):
            i, _, xs, us, m = c
            xs_new, us_new = forward(alphas[i], states, u, k, gain)
            m_new = merit_of(xs_new, us_new, lam, mu)
            ok = m_new < m0
            return (i + 1, ok, jnp.where(ok, xs_new, xs), jnp.where(ok, us_new, us),
                    jnp.where(ok, m_new, m))

        return jax.lax.while_loop(lambda c: (c[0] < alphas.shape[0]) & ~c[1], try_alpha,
                                  (jnp.asarray(0), jnp.asarray(False), states, u, m0))

    def line_search_parallel(states, u, m0, k, gain, lam, mu):
        # Every step size at once; the first that lowers the merit wins (as in the sequential
        # search, which would have stopped there).
        xs_all, us_all = jax.vmap(lambda a: forward(a, states, u, k, gain))(alphas)
        m_all = jax.vmap(lambda xs, us: merit_of(xs, us, lam, mu))(xs_all, us_all)
        accepted = m_all < m0
        ok = jnp.any(accepted)
        first = jnp.argmax(accepted)
        i = jnp.where(ok, first + 1, alphas.shape[0])
        return (i, ok, jnp.where(ok, xs_all[first], states), jnp.where(ok, us_all[first], u),
                jnp.where(ok, m_all[first], m0))

    line_search = line_search_parallel if config.schedule == "fixed" else line_search_sequential

    def gn_step(carry, lam, mu):
        states, u, m0, lm = carry
        a, b = step_jac(states[:-1], u)
        q, hq = stage_model_full(states[1:], st, ctx, lam, mu, config)
        k, gain = recursions.riccati(a, b, u, q, hq, lm, r_diag, hi, algebra=config.stage_algebra,
                                  unroll=config.stage_unroll)
        i, ok, states_new, u_new, m_new = line_search(states, u, m0, k, gain, lam, mu)
        # Levenberg-Marquardt: relax after a full step, stiffen after a shortened or failed one.
        lm = jnp.where(ok & (i == 1), lm * config.lm_decrease,
                       jnp.where(ok, lm * config.lm_increase, lm * config.lm_increase**2))
        lm = jnp.clip(lm, config.lm_min, config.lm_max)
        return states_new, u_new, m_new, lm

    def outer(carry):
        states, u, lm, lam, mu, it, _, prev = carry
        m0 = merit_of(states, u, lam, mu)

        def inner(c, _):
            return gn_step(c, lam, mu), None

        (states, u, m, lm), _ = jax.lax.scan(inner, (states, u, m0, lm), None,
                                             length=config.inner_iterations)
        c = constraint_values(states[1:], st, ctx, config)
        lam = jnp.maximum(0.0, lam + mu * c)
        viol = jnp.max(c - margins)  # violation of the true constraints
        converged = (viol <= 0.5 * config.tolerance) & (
            jnp.abs(prev - m) <= config.early_stop_rtol * (1.0 + jnp.abs(m)))
        if config.penalty_update == "violated":  # per constraint: grow where still violated
            mu = jnp.where(c > 0.0, jnp.minimum(mu * config.mu_growth, config.mu_max), mu)
        else:
            mu = jnp.minimum(mu * config.mu_growth, config.mu_max)
        return states, u, lm, lam, mu, it + 1, converged, m

    states0 = rollout(problem.state, u0, config)
    lam0 = jnp.zeros((config.horizon_steps, config.n_constraints_per_stage), dtype)
    init = (states0, u0, jnp.asarray(config.lm_init, dtype), lam0,
            jnp.full(lam0.shape, config.mu_init, dtype), jnp.asarray(0), jnp.asarray(False),
            jnp.asarray(jnp.inf, dtype))
    if config.schedule == "fixed":  # the whole budget; a converged problem stays frozen
        def outer_frozen(carry, _):
            return _where(carry[6], carry, outer(carry)), None

        (_, u, _, lam, _, it, _, _), _ = jax.lax.scan(outer_frozen, init, None,
                                                     length=config.outer_iterations)
    else:
        _, u, _, lam, _, it, _, _ = jax.lax.while_loop(
            lambda c: (c[5] < config.outer_iterations) & ~c[6], outer, init)
    return u, lam, it * config.inner_iterations


def _fixed_schedule(config: MPCConfig) -> MPCConfig:
    return dataclasses.replace(config, schedule="fixed")


def _where(flag, a, b):
    return jax.tree.map(lambda x, y: jnp.where(flag, x, y), a, b)


def brake_command(state: jax.Array, config: MPCConfig) -> jax.Array:
    """The brake command (2,) [v, omega] from state (4,): the speed less brake_deceleration
    (m/s^2) over one control period (s), at least v_min (m/s), and omega = 0 (rad/s)."""
    v = jnp.maximum(state[3] - config.brake_deceleration * config.control_period, config.v_min)
    return jnp.stack([v, jnp.zeros_like(v)])



def _failure_command(plan_command, g, problem: Problem, config: MPCConfig) -> jax.Array:
    """The command of an infeasible solve (config.on_failure): the brake, or the plan's first
    command where the plan's constraints g (N * C,) are violated less than braking's over the
    first failure_stages stages."""
    brake = brake_command(problem.state, config)
    if config.on_failure == "brake":
        return brake
    c, k = config.n_constraints_per_stage, config.failure_stages
    g_brake = constraints(brake_controls(problem.state, config), problem, config)
    near = lambda x: jnp.max(x.reshape(config.horizon_steps, c)[:k])
    return jnp.where(near(g) < near(g_brake), plan_command, brake)


def solve(problem: Problem, config: MPCConfig = MPCConfig(), init_controls=None, *,
          multi_start: bool = True) -> Solution:
    """Solve one MPC problem; warm start init_controls (N, 2), default: track problem.reference.

    With multi_start, the start is the best of init_controls and the extra candidates of
    ``initial_guess`` (config.warm_start_offsets, config.warm_start_brake); without it, exactly
    init_controls. jit with config static. Gradients of ``objective`` w.r.t. problem data follow
    the envelope theorem (see module docstring); nothing is differentiated through the iterations.

    Any number M >= 0 of pedestrians: the problem is first fitted to the config.max_obstacles
    constraint slots (``fit_obstacles``: padding with masked slots, or keeping the pedestrians
    nearest problem.reference over the horizon; M = 0 is a free-space solve). Solution.multipliers
    follow the fitted slots. Wrong shapes raise a one-line ValueError (``check_problem``).
    """
    problem = fit_obstacles(problem, config)
    n = config.horizon_steps
    if init_controls is not None and jnp.shape(init_controls) != (n, 2):
        raise shape_error("solve init_controls", f"(N, 2) = ({n}, 2)", jnp.shape(init_controls))
    fixed = jax.lax.stop_gradient(problem)
    dtype = jnp.result_type(fixed.state.dtype, jnp.float32)
    if init_controls is None:
        init_controls = warm_start_from_path(fixed.state, fixed.reference, config,
                                             v_max=fixed.v_max)
    init_controls = jax.lax.stop_gradient(jnp.asarray(init_controls, dtype))
    if multi_start:
        init_controls = initial_guess(fixed, config, init_controls)
    u0 = clip_controls(init_controls, config)
    if config.derivative == "unrolled":
        # The returned iterate's own derivative: through the iterations (the "fixed" schedule
        # gives the same iterates in scans, which reverse mode can pass).
        u_diff, lam, iterations = _al_solve(u0, problem, _fixed_schedule(config))
        u = jax.lax.stop_gradient(u_diff)
        lam = jax.lax.stop_gradient(lam)
    else:
        u, lam, iterations = _al_solve(u0, fixed, config)
        u = jax.lax.stop_gradient(u)
        lam = jax.lax.stop_gradient(lam)
    g = constraints(u, fixed, config)
    max_violation = jnp.max(g)
    feasible = max_violation <= config.tolerance
    if config.derivative != "unrolled":
        # Controls, states and command: implicit derivatives at the solution (mpc.implicit);
        # zero where the solve failed. Same values as u.
        u_diff = differentiable_controls(u, problem, lam, feasible, config)
    states = rollout(problem.state, u_diff, config)
    lam = lam.reshape(-1)
    # Envelope theorem: value J(u*), derivative of the Lagrangian at (u*, lambda*).
    lagrangian = objective(u, problem, config) + jnp.dot(lam, constraints(u, problem, config))
    value = objective(u, fixed, config) + lagrangian - jax.lax.stop_gradient(lagrangian)
    v_cmd = jnp.clip(problem.state[3] + u_diff[0, 0] * config.control_period, config.v_min,
                     speed_limit(problem, config))
    plan_command = jnp.stack([v_cmd, u_diff[0, 1]])
    command = jnp.where(feasible, plan_command, _failure_command(plan_command, g, fixed, config))
    return Solution(controls=u_diff, states=states, objective=value, max_violation=max_violation,
                    feasible=feasible, fallback=~feasible, iterations=iterations,
                    command=command, multipliers=lam)
