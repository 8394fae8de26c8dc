"""Where the MPC's kernels are: the static kernel count (trip-weighted, benchmarks.hlo_stats) of
the whole fixed-schedule solve and of cumulative pieces of one Gauss-Newton step (rollout, the
dynamics Jacobians, the stage model, the Riccati recursion) and of the merit, at batch 256.

    python -m benchmarks.mpc_kernels [STAGE_UNROLL] [STAGE_ALGEBRA]

STAGE_ALGEBRA: MPCConfig.stage_algebra (matrix, the default, or scalar).

Compiles on the default backend and analyses its optimized HLO (no timing; the CPU's fusion
differs from a GPU's, so the counts are the structure's, docs/performance.md reads them).
"""
import dataclasses
import sys

import jax
import jax.numpy as jnp

from benchmarks.hlo_stats import hlo_stats
from benchmarks.mpc_problems import random_problem
from shine_cli.config import offline_base
from shine_jax import dynamics, mpc
from shine_jax.mpc import solver as S
from shine_jax.mpc.building import fit_obstacles
from shine_jax.mpc.problem import (
    constraint_values,
    control_cost,
    rollout,
    solver_context,
    stage_model_full,
    state_cost,
)
from shine_jax.mpc.riccati import forward, riccati


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    unroll = int(argv[0]) if argv else 1
    algebra = argv[1] if len(argv) > 1 else "matrix"
    cfg = dataclasses.replace(offline_base().planner.mpc, schedule="fixed", stage_unroll=unroll,
                              stage_algebra=algebra)
    B = 256
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    probs = jax.jit(jax.vmap(lambda k: fit_obstacles(random_problem(k, cfg), cfg)))(keys)

    def count(name, f, *args):
        c = jax.jit(jax.vmap(f)).lower(*args).compile()
        st = hlo_stats(c.as_text())
        print(f"{name:28s} kernels_dyn {st['kernels_dynamic']:8.0f} static "
              f"{st['kernels_static']:5d} flops/item {st['flops_est'] / B:10.3g} bytes/item "
              f"{st['bytes_est'] / B:10.3g}", flush=True)
        return st

    count("solve (whole, fixed)", lambda p: mpc.solve(p, cfg).command, probs)
    N = cfg.horizon_steps
    u = jnp.zeros((B, N, 2))
    dt = cfg.dt
    hi = jnp.array([cfg.a_max, cfg.w_max])

    def pieces(p, u, which):
        ctx = solver_context(p, cfg, cfg.safety_margin)
        w = ctx.weights
        r_diag = jnp.stack([2.0 * w.w_a, 2.0 * w.w_omega])
        states = rollout(p.state, u, cfg)
        if which == "rollout":
            return states
        lam = jnp.zeros((N, cfg.n_constraints_per_stage))
        mu = jnp.full(lam.shape, cfg.mu_init)
        step_jac = jax.vmap(jax.jacfwd(lambda x, uu: dynamics.rk4_step(x, uu, dt), (0, 1)))
        a, b = step_jac(states[:-1], u)
        if which == "jac":
            return a, b
        q, hq = stage_model_full(states[1:], ctx.stages, ctx, lam, mu, cfg)
        if which == "stage":
            return q, hq
        k, gain = riccati(a, b, u, q, hq, jnp.asarray(1.0), r_diag, hi,
                          algebra=cfg.stage_algebra, unroll=cfg.stage_unroll)
        return k, gain

    def merit(p, u):
        ctx = solver_context(p, cfg, cfg.safety_margin)
        x = pieces(p, u, "rollout")[1:]
        lam = jnp.zeros((N, cfg.n_constraints_per_stage))
        penalty = S._al_penalty(constraint_values(x, ctx.stages, ctx, cfg), lam,
                                jnp.full(lam.shape, cfg.mu_init))
        return jnp.sum(state_cost(x, ctx.stages, ctx) + penalty) + control_cost(u, ctx.weights)

    for which in ("rollout", "jac", "stage", "riccati"):
        count(f"cumulative: {which}", lambda p, u, which=which: pieces(p, u, which), probs, u)
    count("rollout + merit", merit, probs, u)

    def line_search_rollouts(p, u):
        states = rollout(p.state, u, cfg)
        k, gain = jnp.zeros((N, 2)), jnp.zeros((N, 2, 4))
        return jax.vmap(lambda a: forward(a, states, u, k, gain, hi, dt,
                                          algebra=cfg.stage_algebra,
                                          unroll=cfg.stage_unroll))(jnp.asarray(S._ALPHAS))

    count("rollout + 6 forward passes", line_search_rollouts, probs, u)
    print("Gauss-Newton steps per solve:", cfg.outer_iterations * cfg.inner_iterations,
          "line-search step sizes:", len(S._ALPHAS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
