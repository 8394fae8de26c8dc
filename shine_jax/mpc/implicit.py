"""Derivatives of the MPC solution by implicit differentiation at the converged solution.

The solver's iterations are not differentiated (they run under stop_gradient). The solution u*
(N, 2) is a KKT point of the problem with the solver's safety margin: with the active
constraints A (those with multiplier lambda_i > 0, held at their value) and the controls at a
bound of the input box with the gradient pushing outward (frozen), the implicit function
theorem gives its derivative along a change dtheta of the problem's arrays (state, goal,
reference, obstacles and radii, cost weights) as the solution du of the equality-constrained
quadratic problem

    minimise 1/2 du' H du + du' (d grad_u L / dtheta) dtheta
    subject to A du + (dc_A / dtheta) dtheta = 0,   du_j = 0 for frozen controls,

with L = J + sum_active lambda_i c_i the Lagrangian and H its Hessian in u. It is solved by a few
augmented-Lagrangian (Uzawa) iterations on the linear system, (H + mu A'A) du = -r - A'(nu +
mu r_c), nu += mu (A du + r_c), with one dense (2N x 2N) inverse (mu = MPCConfig.mu_max): the
iterations remove the penalty's O(1/mu) error, so float32 stays accurate. This is the
derivative of a non-degenerate local optimum (strict complementarity: no constraint about to
switch); ``jax.custom_jvp`` rule, linear in the tangents, so ``jax.jvp``, ``jax.vjp`` and
``jax.grad`` all work, under jit and vmap.

Where the solve failed (``ok`` false; Solution.fallback is set and the command is the brake) the
derivative is zero, and a non-finite linear solve (a singular Hessian) gives zero too: never
NaN. ``stationarity_residual`` measures how far u* is from a KKT point.

This is ``MPCConfig.derivative = "implicit"``, the default: the derivative of the converged
solution. Where the early stop ends the solve before convergence it is not the derivative of
the returned iterate (``"unrolled"`` gives that one; docs/differentiable.md, "Which derivative",
has the measured gap).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from shine_jax.mpc.config import MPCConfig, Problem
from shine_jax.mpc.problem import (
    constraint_values,
    control_cost,
    rollout,
    solver_context,
    state_cost,
)
from shine_jax.numerics import inverse

_BOUND_TOL = 1e-6  # a control within this of its bound counts as at the bound
_UZAWA_ITERATIONS = 4  # iterations on the linear KKT system (each one a matrix-vector pair)


def _lagrangian_parts(controls, problem: Problem, config: MPCConfig):
    """(cost J, constraints c (N, C)) of controls (N, 2) with the solver's safety margin."""
    ctx = solver_context(problem, config, config.safety_margin)
    x = rollout(problem.state, controls, config)[1:]
    cost = jnp.sum(state_cost(x, ctx.stages, ctx)) + control_cost(controls, ctx.weights)
    return cost, constraint_values(x, ctx.stages, ctx, config)


def lagrangian(controls, problem: Problem, multipliers, config: MPCConfig):
    """J(u) + sum_active lambda c(u), active: lambda > 0 (multipliers (N, C)); a scalar."""
    cost, c = _lagrangian_parts(controls, problem, config)
    return cost + jnp.sum(jnp.where(multipliers > 0.0, multipliers * c, 0.0))


def stationarity_residual(controls, problem: Problem, multipliers, config: MPCConfig):
    """max |grad_u L| over the free controls at u = controls (0 at an exact KKT point)."""
    grad = jax.grad(lagrangian)(controls, problem, multipliers, config)
    hi = jnp.array([config.a_max, config.w_max], controls.dtype)
    return jnp.max(jnp.where(_at_bound(controls, grad, hi), 0.0, jnp.abs(grad)))


def _at_bound(u, grad, hi):
    return ((u <= -hi + _BOUND_TOL) & (grad > 0)) | ((u >= hi - _BOUND_TOL) & (grad < 0))


def differentiable_controls(controls, problem: Problem, multipliers, ok, config: MPCConfig):
    """The solution controls (N, 2) with implicit derivatives w.r.t. ``problem``'s arrays.

    controls: the solver's u* (returned unchanged); multipliers (N, C): its final lambda; ok ():
    whether to differentiate (false: zero derivative). jit/vmap-able."""
    return _solution(jax.lax.stop_gradient(controls), problem,
                     jax.lax.stop_gradient(multipliers), jax.lax.stop_gradient(ok), config)


@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def _solution(controls, problem, multipliers, ok, config):
    del problem, multipliers, ok, config
    return controls


@_solution.defjvp
def _solution_jvp(config, primals, tangents):
    # JAX traces this rule when it differentiates the scan or loop around the step, outside the
    # planner's matmul-precision context: without one of its own, a GPU multiplies float32
    # matrices at reduced (TF32-class) precision. With several tangents at once (jax.jacfwd)
    # the Uzawa products below are matrix-matrix ones, and mu = 1e4 times their rounding made
    # the closed loop's derivative diverge (docs/history/benchmarks-2026-12.md, "The NaN in
    # forward mode").
    with jax.default_matmul_precision("highest"):
        return _tangent_solution(config, primals, tangents)


def _tangent_solution(config, primals, tangents):
    """(u*, du*) of the linearised KKT system (see the module docstring)."""
    u, problem, lam, ok = primals
    dproblem = tangents[1]
    shape = u.shape
    active = lam > 0.0

    def grad_u(p):
        return jax.grad(lagrangian)(u, p, lam, config)

    def held(v, p):  # active constraints (N * C,), zero elsewhere
        return jnp.where(active, _lagrangian_parts(v, p, config)[1], 0.0).reshape(-1)

    grad, r = jax.jvp(grad_u, (problem,), (dproblem,))
    r_c = jax.jvp(lambda p: held(u, p), (problem,), (dproblem,))[1]
    hi = jnp.array([config.a_max, config.w_max], u.dtype)
    free = (~_at_bound(u, grad, hi)).reshape(-1).astype(u.dtype)
    flat = lambda v: lagrangian(v.reshape(shape), problem, lam, config)
    hess = jax.hessian(flat)(u.reshape(-1)) * free[:, None] * free[None, :]
    jac = jax.jacfwd(lambda v: held(v.reshape(shape), problem))(u.reshape(-1)) * free[None, :]
    mu = config.mu_max
    inv = inverse(hess + mu * jac.T @ jac + jnp.diag(1.0 - free))
    inv = jnp.where(ok & jnp.all(jnp.isfinite(inv)), inv, jnp.zeros_like(inv))
    r = r.reshape(-1) * free

    def uzawa(nu, _):
        du = -inv @ (r + jac.T @ (nu + mu * r_c))
        return nu + mu * (jac @ du + r_c), du

    _, dus = jax.lax.scan(uzawa, jnp.zeros_like(r_c), None, length=_UZAWA_ITERATIONS)
    return u, dus[-1].reshape(shape)
