"""plan: the guidance phases composed into a GuidanceResult (the module is not named plan so
that shine_jax.guidance.plan stays the function).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax import costs
from shine_jax.guidance.classes import pick_classes, waypoint_candidates
from shine_jax.guidance.config import (
    STATUS_GOAL_IN_COLLISION,
    STATUS_INVALID_INPUT,
    STATUS_NO_PATH,
    STATUS_OK,
    STATUS_START_IN_COLLISION,
    GuidanceConfig,
    GuidanceResult,
)
from shine_jax.guidance.roadmap import (
    admit_connectors,
    beam_search,
    draw_bridges,
    node_rules,
    roadmap_classes,
    visibility_rounds,
)
from shine_jax.guidance.sampling import draw_samples
from shine_jax.guidance.scene import Scene, prepare_scene
from shine_jax.guidance.smoothing import smooth_candidates


def result_status(sc: Scene, n_valid: jax.Array) -> jax.Array:
    """GuidanceResult.status: the highest code that applies, () int32."""
    status = jnp.where(n_valid > 0, STATUS_OK, STATUS_NO_PATH)
    status = jnp.where(jnp.any(sc.goal_ok), status, STATUS_GOAL_IN_COLLISION)
    status = jnp.where(sc.start_ok, status, STATUS_START_IN_COLLISION)
    return jnp.where(sc.input_ok, status, STATUS_INVALID_INPUT).astype(jnp.int32)


def plan(key: jax.Array, *, start: jax.Array, start_velocity: jax.Array, goals: jax.Array,
         goal_costs: jax.Array, obstacles: jax.Array, obstacle_radii: jax.Array,
         config: GuidanceConfig, obstacle_mask: jax.Array | None = None) -> GuidanceResult:
    """Plan up to config.n_paths guidance paths in distinct homology classes.

    key: PRNG key; start (2,) m; start_velocity (2,) m/s; goals (G, 2) m, reached at step N;
    goal_costs (G,); obstacles (M, N+1, 2) m at t_k = k dt; obstacle_radii (M,) m (the robot radius
    is added); obstacle_mask (M,) bool, True for obstacles that count (default all).
    jit with static_argnames="config"; vmap over scenes. See the package docstring for the
    algorithm (its numbered phases are the private functions called here) and the handling of
    bad input.
    """
    cfg = config
    sc = prepare_scene(start, start_velocity, goals, goal_costs, obstacles, obstacle_radii,
                        obstacle_mask, cfg)
    samples = draw_samples(key, sc, cfg)
    vis = visibility_rounds(sc, samples, cfg)
    con = node_rules(sc, samples, vis, cfg)
    br = draw_bridges(sc, samples, vis, con, cfg)
    h_sub, h_poly, h_bridge = roadmap_classes(sc, samples, con, br, cfg)
    rm = admit_connectors(sc, samples, con, h_sub, h_poly, cfg)
    done_cost, done_seq = beam_search(rm, cfg)
    cands = waypoint_candidates(sc, vis, rm, br, h_bridge, done_cost, done_seq, cfg)
    pwl, slot_ok, goal_index, rep = pick_classes(sc, cands, cfg)
    final, valid, h_final, alpha = smooth_candidates(sc, pwl, slot_ok, cfg)

    n_valid = jnp.sum(valid).astype(jnp.int32)
    zero = jnp.zeros((cfg.n_paths,), final.dtype)
    return GuidanceResult(
        paths=final,
        valid=valid,
        h=h_final,
        length=jnp.where(valid, costs.path_length(final), zero),
        acceleration=jnp.where(valid, costs.acceleration_cost(final, cfg.dt, sc.start_velocity),
                               zero),
        goal_index=jnp.where(valid, goal_index, 0).astype(jnp.int32),
        goal_cost=jnp.where(valid, sc.goal_costs[goal_index], zero),
        smoothed=alpha > 0,
        smoothing=alpha,
        n_valid=n_valid,
        status=result_status(sc, n_valid),
        n_classes=jnp.sum(rep).astype(jnp.int32),
        n_guards=((sc.start_ok & sc.plannable).astype(jnp.int32)
                  + jnp.sum(con.is_guard).astype(jnp.int32)),
        n_connectors=jnp.sum(rm.on).astype(jnp.int32),
    )
