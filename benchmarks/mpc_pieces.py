"""Cumulative prefixes of one Gauss-Newton step of the MPC solver (`shine_jax.mpc.solver`), for
the kernel counts (benchmarks.mpc_kernels) and the timings (benchmarks.profile --parts mpc_step)
of where a step's time goes.

Each prefix is a function (problem, controls (N, 2)) -> arrays, one per problem (vmap it over a
batch): rollout (the states under the controls), + jac (the RK4 step's Jacobians), + stage (the
stage model: gradients and Gauss-Newton Hessians of costs and penalties), + riccati (the
backward recursion: feedforward and gains), + forward (the line search's six rollouts, one per
step size), + merit (their merits and the first step size that lowers the merit: the whole step
but for the Levenberg-Marquardt update). Multipliers are zero and penalties at mu_init, as at a
solve's first step. The pieces call the solver's own functions (mpc.riccati, solver.merit,
its step sizes); only their order is written here, as in solver._al_solve's gn_step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax import dynamics
from shine_jax.mpc import solver as S
from shine_jax.mpc.config import MPCConfig
from shine_jax.mpc.problem import rollout, solver_context, stage_model_full
from shine_jax.mpc.recursions import forward, riccati

PIECES = ("rollout", "jac", "stage", "riccati", "forward", "merit")


def gn_step_prefixes(config: MPCConfig) -> list[tuple[str, object]]:
    """[(piece, fn(problem, controls))] for PIECES, each ending after that piece."""
    n, dt = config.horizon_steps, config.dt
    step_jac = jax.vmap(jax.jacfwd(lambda x, u: dynamics.rk4_step(x, u, dt), (0, 1)))

    def upto(last):
        def fn(problem, u):
            ctx = solver_context(problem, config, config.safety_margin)
            w = ctx.weights
            hi = jnp.array([config.a_max, config.w_max], u.dtype)
            r_diag = jnp.stack([2.0 * w.w_a, 2.0 * w.w_omega]).astype(u.dtype)
            states = rollout(problem.state, u, config)
            if last == "rollout":
                return states
            a, b = step_jac(states[:-1], u)
            if last == "jac":
                return a, b
            lam = jnp.zeros((n, config.n_constraints_per_stage), u.dtype)
            mu = jnp.full(lam.shape, config.mu_init, u.dtype)
            q, hq = stage_model_full(states[1:], ctx.stages, ctx, lam, mu, config)
            if last == "stage":
                return q, hq
            k, gain = riccati(a, b, u, q, hq, jnp.asarray(config.lm_init, u.dtype), r_diag, hi,
                              algebra=config.stage_algebra, unroll=config.stage_unroll)
            if last == "riccati":
                return k, gain
            alphas = jnp.asarray(S._ALPHAS, u.dtype)
            xs, us = jax.vmap(lambda al: forward(al, states, u, k, gain, hi, dt,
                                                 algebra=config.stage_algebra,
                                                 unroll=config.stage_unroll))(alphas)
            if last == "forward":
                return xs, us
            m_all = jax.vmap(lambda x, uu: S.merit(x, uu, lam, mu, ctx, config))(xs, us)
            accepted = m_all < S.merit(states, u, lam, mu, ctx, config)
            first = jnp.argmax(accepted)
            return xs[first], us[first], jnp.any(accepted)
        return fn

    return [(piece, upto(piece)) for piece in PIECES]
