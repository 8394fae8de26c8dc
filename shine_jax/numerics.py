"""Small numerics shared by the library and the simulator: norms with finite gradients, angle wrap.

One home for them, so that every module computes a distance and an angle the same way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def norm(x: jax.Array, *, keepdims: bool = False, tiny: float = 0.0) -> jax.Array:
    """Euclidean norm over the last axis, exactly 0 where the squared norm is <= tiny, with a
    finite (zero) gradient there instead of the NaN of jnp.linalg.norm at 0. x (..., d);
    returns (...) or (..., 1) with keepdims."""
    sq = jnp.sum(x * x, axis=-1, keepdims=keepdims)
    pos = sq > tiny
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def smooth_norm(x: jax.Array, eps: float) -> jax.Array:
    """sqrt(|x|^2 + eps) over the last axis: never 0, smooth everywhere (a distance that stays
    differentiable through coincident points). x (..., d); returns (...)."""
    return jnp.sqrt(jnp.sum(x * x, -1) + eps)


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle a (rad, any shape) wrapped to [-pi, pi]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))
