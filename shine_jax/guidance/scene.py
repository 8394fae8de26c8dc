"""Phase 0 of plan: the inputs cast to one dtype, checked, sanitised (nothing non-finite left)
and their feasibility flags (input, start and goals).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from shine_jax.guidance.config import GuidanceConfig
from shine_jax.guidance.geometry import squared_norm


@dataclasses.dataclass(frozen=True)
class Scene:
    """Sanitised inputs of one plan (nothing non-finite left) and their feasibility flags.

    start, start_velocity (2,); goals (G, 2), goal_costs (G,); obstacles (M, N+1, 2) (0 where
    masked); mask (M,) bool, maskf (M,) as floats; check2 (M,) squared radius + robot_radius (the
    acceptance test), clear2 (M,) squared planning radius (+ clearance_margin), plan_r (M,) that
    radius (m); -1 where masked. input_ok, start_ok, plannable () bool; goal_ok (G,) bool.
    """

    start: jax.Array
    start_velocity: jax.Array
    goals: jax.Array
    goal_costs: jax.Array
    obstacles: jax.Array
    mask: jax.Array
    maskf: jax.Array
    check2: jax.Array
    plan_r: jax.Array
    clear2: jax.Array
    input_ok: jax.Array
    start_ok: jax.Array
    goal_ok: jax.Array
    plannable: jax.Array


def prepare_scene(start, start_velocity, goals, goal_costs, obstacles, obstacle_radii,
                   obstacle_mask, cfg: GuidanceConfig) -> Scene:
    """Casts plan's inputs to one float dtype, checks their shapes (ValueError) and sanitises
    them so that nothing non-finite enters the computation (see the package docstring)."""
    n = cfg.horizon_steps
    if n < 2:
        raise ValueError("horizon_steps must be >= 2")
    dtype = jnp.result_type(jnp.float32, jnp.asarray(obstacles).dtype, jnp.asarray(start).dtype)
    start = jnp.asarray(start, dtype)
    start_velocity = jnp.asarray(start_velocity, dtype)
    goals = jnp.asarray(goals, dtype)
    goal_costs = jnp.asarray(goal_costs, dtype)
    obstacles = jnp.asarray(obstacles, dtype)
    radii = jnp.asarray(obstacle_radii, dtype)
    m = obstacles.shape[0]
    if obstacles.shape[1:] != (n + 1, 2):
        raise ValueError(f"obstacles must be (M, {n + 1}, 2), got {obstacles.shape}")
    mask = (jnp.ones((m,), bool) if obstacle_mask is None
            else jnp.asarray(obstacle_mask, bool))

    obs_finite = jnp.all(jnp.isfinite(obstacles), axis=(1, 2))
    bad_obstacle = mask & (~obs_finite | ~jnp.isfinite(radii) | (radii < 0))
    input_ok = (jnp.all(jnp.isfinite(start)) & jnp.all(jnp.isfinite(start_velocity))
                & jnp.all(jnp.isfinite(goals)) & jnp.all(jnp.isfinite(goal_costs))
                & ~jnp.any(bad_obstacle))
    start = jnp.where(jnp.isfinite(start), start, 0.0)
    start_velocity = jnp.where(jnp.isfinite(start_velocity), start_velocity, 0.0)
    goals = jnp.where(jnp.isfinite(goals), goals, start)
    goal_costs = jnp.where(jnp.isfinite(goal_costs), goal_costs, 0.0)
    mask = mask & ~bad_obstacle
    obstacles = jnp.where(mask[:, None, None] & jnp.isfinite(obstacles), obstacles, 0.0)
    radius = jnp.where(mask, radii, 0.0) + cfg.robot_radius
    check2 = jnp.where(mask, radius * radius, -1.0)  # the acceptance test
    plan_r = radius + cfg.clearance_margin
    clear2 = jnp.where(mask, plan_r * plan_r, -1.0)  # planning, slightly inflated

    start_ok = jnp.all(squared_norm(start - obstacles[:, 0]) >= clear2)
    # (G,)
    goal_ok = jnp.all(squared_norm(goals[:, None] - obstacles[None, :, n]) >= clear2, axis=1)
    goal_ok = goal_ok & input_ok
    return Scene(start=start, start_velocity=start_velocity, goals=goals, goal_costs=goal_costs,
                  obstacles=obstacles, mask=mask, maskf=mask.astype(dtype), check2=check2,
                  plan_r=plan_r, clear2=clear2, input_ok=input_ok, start_ok=start_ok,
                  goal_ok=goal_ok, plannable=input_ok & start_ok & jnp.any(goal_ok))
