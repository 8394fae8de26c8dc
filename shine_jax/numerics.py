"""Small numerics shared by the library and the simulator: norms with finite gradients, angle wrap,
a pytree's floats cast to one precision.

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


def _gauss_jordan_inverse(a: jax.Array) -> jax.Array:
    """Inverse of one (n, n) matrix by Gauss-Jordan elimination with partial pivoting, in plain
    XLA operations (n sequential eliminations of the (n, 2n) augmented matrix). A singular
    matrix gives non-finite entries."""
    n = a.shape[-1]
    rows = jnp.arange(n)

    def eliminate(k, m):
        pivot = jnp.argmax(jnp.where(rows >= k, jnp.abs(m[:, k]), -1.0))
        m = m[jnp.where(rows == k, pivot, jnp.where(rows == pivot, k, rows))]  # swap k, pivot
        pivot_row = m[k] / m[k, k]
        m = m - jnp.where(rows == k, 0.0, m[:, k])[:, None] * pivot_row[None, :]
        return m.at[k].set(pivot_row)

    augmented = jnp.concatenate([a, jnp.eye(n, dtype=a.dtype)], axis=1)
    return jax.lax.fori_loop(0, n, eliminate, augmented)[:, n:]


def inverse(a: jax.Array) -> jax.Array:
    """Matrix inverse of a (..., n, n), the same on every backend up to rounding; a singular
    matrix gives non-finite entries (callers mask them).

    On the CPU it avoids jaxlib's LAPACK kernels: in jaxlib 0.10 a batched LAPACK call (a
    vmapped jnp.linalg.inv) splits its batch over XLA's intra-op thread pool from inside a
    worker of that pool and blocks until the pieces finish, so two such calls running at once
    on a two-thread pool (a 2-core machine) wait on each other forever (docs/differentiable.md,
    "CPU deadlock"). Elsewhere: jnp.linalg.inv."""
    cpu = jnp.vectorize(_gauss_jordan_inverse, signature="(n,n)->(n,n)")
    return jax.lax.platform_dependent(a, cpu=cpu, default=jnp.linalg.inv)


def cast_floats(tree, dtype):
    """The pytree with every floating leaf cast to dtype (e.g. jnp.float64 with x64 on, to check
    a float32 computation); integer and bool leaves unchanged."""
    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(cast, tree)
