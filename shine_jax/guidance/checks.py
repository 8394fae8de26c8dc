"""Paths from outside plan: path_clear, plan's acceptance test for any path, and with_path,
which inserts such a path into a GuidanceResult as a valid class.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax import costs
from shine_jax.guidance.config import STATUS_OK, GuidanceConfig, GuidanceResult
from shine_jax.guidance.geometry import path_ok


def path_clear(path: jax.Array, obstacles: jax.Array, obstacle_radii: jax.Array, *,
               config: GuidanceConfig, obstacle_mask: jax.Array | None = None) -> jax.Array:
    """plan's acceptance test for any path (N+1, 2): finite, at least radius + robot_radius from
    every unmasked obstacle (M, N+1, 2) at every step, and within the speed limit. () bool."""
    mask = (jnp.ones(obstacles.shape[0], bool) if obstacle_mask is None
            else jnp.asarray(obstacle_mask, bool))
    radius = jnp.where(mask, obstacle_radii, 0.0) + config.robot_radius
    check2 = jnp.where(mask, radius * radius, -1.0)
    obstacles = jnp.where(mask[:, None, None], obstacles, 0.0)
    return path_ok(path, obstacles, check2, config) & jnp.all(jnp.isfinite(path))


def with_path(result: GuidanceResult, path: jax.Array, h: jax.Array, *,
              start_velocity: jax.Array, config: GuidanceConfig, insert: jax.Array
              ) -> tuple[GuidanceResult, jax.Array]:
    """Adds path (N+1, 2) with H_ref h (M,) as a valid candidate when insert () is True: into
    the first invalid slot, else over the last (most expensive) class. Returns the result and the
    slot used (-1 when nothing was inserted). J_len and J_acc are computed as plan does."""
    k = result.valid.shape[0]
    slot = jnp.where(jnp.all(result.valid), k - 1, jnp.argmin(result.valid)).astype(jnp.int32)
    at = (jnp.arange(k) == slot) & insert
    put = lambda old, new: jnp.where(at.reshape((k,) + (1,) * (old.ndim - 1)), new, old)
    dtype = result.paths.dtype
    valid = result.valid | at
    return result.replace(
        paths=put(result.paths, path.astype(dtype)[None]), valid=valid,
        h=put(result.h, h.astype(dtype)[None]),
        length=put(result.length, costs.path_length(path).astype(dtype)),
        acceleration=put(result.acceleration,
                         costs.acceleration_cost(path, config.dt, start_velocity).astype(dtype)),
        goal_index=put(result.goal_index, 0), goal_cost=put(result.goal_cost, 0.0),
        smoothed=put(result.smoothed, False), smoothing=put(result.smoothing, 0.0),
        n_valid=jnp.sum(valid).astype(jnp.int32),
        status=jnp.where(insert, STATUS_OK, result.status).astype(jnp.int32),
    ), jnp.where(insert, slot, -1).astype(jnp.int32)
