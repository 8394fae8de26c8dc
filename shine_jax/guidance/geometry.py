"""Space-time geometry on fixed shapes: exact segment-versus-disk visibility, the acceptance
test of returned paths, resampling of waypoints at every step and small index helpers.

Points are (x, y, k): metres and the step index k (t = k dt); obstacles (M, N+1, 2) are
wires, linear in time between steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax.guidance.config import GuidanceConfig

SPEED_TOL = 1e-4  # relative slack of the speed check on returned paths


def squared_norm(x: jax.Array) -> jax.Array:
    """Squared norm over a last axis of size 2 (written out: XLA then fuses it)."""
    return x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1]


def _enters(x0, y0, dx, dy, cc):
    """Whether the relative motion (x0, y0) + t (dx, dy), t in [0, 1], enters the disk of squared
    radius cc: an end inside, or the closest approach interior (0 < -r0.d < |d|^2) and within
    reach ((r0 x d)^2 < cc |d|^2), division-free. Broadcasting arrays -> bool."""
    x1, y1 = x0 + dx, y0 + dy
    dd = dx * dx + dy * dy
    dot = x0 * dx + y0 * dy
    cross = x0 * dy - y0 * dx
    return ((x0 * x0 + y0 * y0 < cc) | (x1 * x1 + y1 * y1 < cc)
            | ((dot < 0) & (dot + dd > 0) & (cross * cross < cc * dd)))


def segment_clear(pa, ka, pb, kb, obstacles, clear2, *, straight: bool = False):
    """True where the space-time segment (pa, ka) -> (pb, kb) avoids every inflated disk.

    pa, pb (..., 2) m; ka, kb (...) steps (any order); obstacles (M, N+1, 2); clear2 (M,) squared
    inflated radii (negative: ignored). Exact: on each step interval the relative motion r0 + t d,
    t in [0, 1], is linear and is tested by _enters. straight: every wire is one straight
    space-time segment (constant velocity, row k = row 0 + k/N (row N - row 0)), so the relative
    motion is linear over the whole span [ka, kb] and one test per wire replaces the N per-step
    ones (equal up to rounding; GuidanceConfig.straight_wires). Returns (...) bool.
    """
    if straight:
        return _straight_segment_clear(pa, ka, pb, kb, obstacles, clear2)
    dtype = obstacles.dtype
    n = obstacles.shape[-2] - 1
    j = jnp.arange(n, dtype=dtype)  # interval j is [j, j + 1]
    ka = jnp.asarray(ka, dtype)[..., None]
    kb = jnp.asarray(kb, dtype)[..., None]
    span = kb - ka
    inv = 1.0 / jnp.where(span == 0, 1.0, span)
    e = pb - pa
    lam = (j - ka) * inv  # (..., N), used inside the span only
    ox, oy = obstacles[:, :-1, 0], obstacles[:, :-1, 1]  # (M, N)
    dox, doy = obstacles[:, 1:, 0] - ox, obstacles[:, 1:, 1] - oy
    x0 = (pa[..., 0, None] + lam * e[..., 0, None])[..., None, :] - ox  # (..., M, N)
    y0 = (pa[..., 1, None] + lam * e[..., 1, None])[..., None, :] - oy
    dx = (e[..., 0, None] * inv)[..., None, :] - dox  # relative motion over the interval
    dy = (e[..., 1, None] * inv)[..., None, :] - doy
    inside = _enters(x0, y0, dx, dy, clear2[:, None])
    in_span = (j >= jnp.minimum(ka, kb)) & (j < jnp.maximum(ka, kb))  # (..., N)
    return ~jnp.any(inside & in_span[..., None, :], axis=(-2, -1))


def _straight_segment_clear(pa, ka, pb, kb, obstacles, clear2):
    """segment_clear for straight wires: the wire at step k is o_0 + (k / N) (o_N - o_0), so the
    relative motion from (ka) to (kb) is one linear piece; a zero span is clear (no interval)."""
    dtype = obstacles.dtype
    n = obstacles.shape[-2] - 1
    ka = jnp.asarray(ka, dtype)[..., None]
    kb = jnp.asarray(kb, dtype)[..., None]
    o0, rate = obstacles[:, 0], (obstacles[:, n] - obstacles[:, 0]) / n  # (M, 2), m per step
    x0 = pa[..., 0, None] - (o0[:, 0] + ka * rate[:, 0])  # (..., M)
    y0 = pa[..., 1, None] - (o0[:, 1] + ka * rate[:, 1])
    dx = pb[..., 0, None] - (o0[:, 0] + kb * rate[:, 0]) - x0
    dy = pb[..., 1, None] - (o0[:, 1] + kb * rate[:, 1]) - y0
    inside = _enters(x0, y0, dx, dy, clear2)
    return ~jnp.any(inside, axis=-1) | (ka[..., 0] == kb[..., 0])


def space_time_visible(pa, ka, pb, kb, obstacles, clear2, config: GuidanceConfig):
    """Space-time visibility: different steps, speed <= v_max and a clear segment (per step, or
    once per wire with config.straight_wires). (...) bool."""
    dk = jnp.abs(jnp.asarray(kb - ka, obstacles.dtype))
    reach = config.max_velocity * config.dt * dk
    fast_ok = squared_norm(pb - pa) <= reach * reach
    return (dk > 0) & fast_ok & segment_clear(pa, ka, pb, kb, obstacles, clear2,
                                              straight=config.straight_wires)


def first_true(flags: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
    """Indices of the first `size` True entries of flags (n,), in order, padded with 0; and
    which of them exist. (jnp.nonzero(size=...) compiles ~4x slower on CPU.)"""
    order = jnp.argsort(~flags, stable=True)
    if size > flags.shape[0]:
        order = jnp.concatenate([order, jnp.zeros((size - flags.shape[0],), order.dtype)])
    on = jnp.arange(size) < jnp.sum(flags)
    return jnp.where(on, order[:size], 0), on


def resample(knot_k: jax.Array, knot_p: jax.Array, n: int) -> jax.Array:
    """Piecewise-linear path through waypoints (W,) steps, (W, 2) m, at steps 0..n -> (n+1, 2).

    knot_k must be nondecreasing; the path is constant before the first and after the last knot.
    """
    steps = jnp.arange(n + 1, dtype=knot_p.dtype)
    w = knot_k.shape[0]
    i = jnp.clip(jnp.sum(knot_k[None, :] <= steps[:, None], axis=1) - 1, 0, w - 2)
    k0, k1 = knot_k[i], knot_k[i + 1]
    span = k1 - k0
    lam = jnp.where(span > 0, jnp.clip((steps - k0) / jnp.where(span > 0, span, 1.0), 0.0, 1.0),
                    1.0)
    return knot_p[i] + lam[:, None] * (knot_p[i + 1] - knot_p[i])


def path_ok(path, obstacles, clear2, config: GuidanceConfig):
    """Collision-free at every step and within the speed limit: path (..., N+1, 2) -> (...)."""
    d2 = squared_norm(path[..., None, :, :] - obstacles)  # (..., M, N+1)
    free = jnp.all(d2 >= clear2[:, None], axis=(-2, -1))
    step = config.max_velocity * config.dt * (1.0 + SPEED_TOL)
    slow = jnp.all(squared_norm(jnp.diff(path, axis=-2)) <= step * step, axis=-1)
    return free & slow


def step_velocity(p0, k0, p1, k1, dt: float) -> jax.Array:
    """Velocity (..., 2) m/s from (p0 (..., 2), step k0 (...)) to (p1, k1); at least a step."""
    return (p1 - p0) / (jnp.maximum(k1 - k0, 1.0) * dt)[..., None]
