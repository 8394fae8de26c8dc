"""The unguided backup solve (T-MPC++'s non-guided planner) and the all-classes solve."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax import mpc


def backup_init(config: mpc.MPCConfig, problem, mpc_state, warm, warm_valid):
    """The backup's initial controls: the warm start, else the straight line's."""
    return jnp.where(warm_valid, warm, mpc.warm_start_from_path(
        mpc_state, problem.reference, config, v_max=problem.v_max))


def rescued(sol, backup):
    """sol where it is feasible, else backup where that is, else sol."""
    use = ~sol.feasible & backup.feasible
    return jax.tree.map(lambda b, a: jnp.where(use, b, a), backup, sol)


def unguided(problem):
    """The backup's problem: the straight reference, no half-planes (T-MPC++'s non-guided
    planner)."""
    return problem.replace(plane_mask=jnp.zeros(problem.obstacle_mask.shape, bool))


def with_backup(config: mpc.MPCConfig, sol, problem, mpc_state, warm, warm_valid):
    """sol, or the unguided MPC's solution where sol failed and the unguided one did not."""
    def rescue(sol):
        init = backup_init(config, problem, mpc_state, warm, warm_valid)
        return rescued(sol, mpc.solve(unguided(problem), config, init))

    return jax.lax.cond(sol.feasible, lambda s: s, rescue, sol)


def solve_beside_backup(config: mpc.MPCConfig, problem, reference, init, mpc_state, warm,
                         warm_valid):
    """The guided solve and the unguided backup as one vmapped solve of two problems."""
    refs = jnp.stack([reference, problem.reference])
    inits = jnp.stack([init, backup_init(config, problem, mpc_state, warm, warm_valid)])
    planes = jnp.stack([jnp.ones_like(problem.obstacle_mask), jnp.zeros_like(
        problem.obstacle_mask)])  # the guided solve keeps its half-planes, the backup none
    both = jax.vmap(lambda r, u, m: mpc.solve(problem.replace(reference=r, plane_mask=m),
                                              config, u))(refs, inits, planes)
    return rescued(jax.tree.map(lambda x: x[0], both), jax.tree.map(lambda x: x[1], both))


def solve_all(config: mpc.MPCConfig, problem, g, class_costs, index, has_class, warm, same):
    """MPC on every class in parallel; the best-ranked feasible class wins."""
    k = g.valid.shape[0]
    inits = jax.vmap(lambda p: mpc.warm_start_from_path(problem.state, p, config,
                                                        v_max=problem.v_max))(g.paths)
    inits = jnp.where((same & (jnp.arange(k) == index))[:, None, None], warm, inits)
    sols = jax.vmap(lambda ref, u: mpc.solve(problem.replace(reference=ref), config, u,
                                             multi_start=False))(g.paths, inits)
    # Rank: the selection cost, with the selected (consistency-adjusted) class first.
    rank = jnp.where(jnp.arange(k) == index, -jnp.inf, class_costs)
    eligible = g.valid & sols.feasible
    pick = jnp.argmin(jnp.where(eligible, rank, jnp.inf))
    pick = jnp.where(jnp.any(eligible), pick, index)
    best = jax.tree_util.tree_map(lambda a: a[pick], sols)
    return best, jnp.where(has_class, pick, index)
