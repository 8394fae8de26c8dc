"""H-signatures of piecewise-linear space-time paths without angles: the loop "chord, then the
path backwards" is spanned by a fan of triangles, and its linking number with a wire is the
signed number of wire segments piercing the fan (equal to homology.h_signature of the
resampled path; see tests/test_guidance.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax.guidance.geometry import squared_norm
from shine_jax.homology import WIRE_OFFSET


def triangle_fan(way_p: jax.Array, way_k: jax.Array):
    """The fan of triangles (w_0, w_{i+1}, w_i) spanning a path's H_ref loop, apex-relative.

    way_p (..., W, 2) m and way_k (..., W) steps: waypoints in time order, first = start, last =
    end (trailing waypoints may repeat the last one exactly). Returns, per triangle (..., W-2):
    shift (..., W-2, 2) to add to wire positions (apex-relative, and displaced by
    homology.WIRE_OFFSET to the right of start-to-end, as h_signature does), apex step (..., W-2),
    and corners b = w_{i+1} - w_0, c = w_i - w_0 as (..., W-2, 3) in (x, y, k).
    """
    dtype = way_p.dtype
    d = way_p[..., -1, :] - way_p[..., 0, :]
    length = jnp.sqrt(squared_norm(d))[..., None]
    right = jnp.where(length > 1e-9, jnp.stack([d[..., 1], -d[..., 0]], -1)
                      / jnp.where(length > 1e-9, length, 1.0), jnp.array([0.0, -1.0], dtype))
    a_p, a_k = way_p[..., 0, :], way_k[..., 0]
    way = jnp.concatenate([way_p - a_p[..., None, :], (way_k - a_k[..., None])[..., None]], -1)
    tri = way.shape[-2] - 2
    shift = jnp.broadcast_to((WIRE_OFFSET * right - a_p)[..., None, :], way.shape[:-2] + (tri, 2))
    apex_k = jnp.broadcast_to(a_k[..., None], shift.shape[:-1])
    return shift, apex_k, way[..., 2:, :], way[..., 1:-1, :]


def pierce_counts(shift, apex_k, b, c, obstacles, *, straight: bool = False):
    """Signed number of times each wire pierces each triangle: (T,) triangles -> (T, M).

    Triangles from triangle_fan (flattened); obstacles (M, N+1, 2). Wire segment P -> Q (consecutive
    knots) pierces triangle (0, b, c) when its Plucker sides against the three edges agree and
    P and Q lie on opposite sides of the plane (half-open: a vertex on the plane counts as below);
    +1 in the direction of b x c. With the wire knots O_j = (o_j, t_j) and the apex shift S,
    P = O_j + S, Q = O_{j+1} + S and P x Q = O_j x O_{j+1} + S x D_j (D_j = O_{j+1} - O_j), so
    b . (P x Q) = b . W_j + (b x S) . D_j: per triangle and wire segment 16 multiply-adds.
    The knots are every step (t_j = j), or with straight (each wire one straight space-time
    segment: constant velocity; GuidanceConfig.straight_wires) only steps 0 and N: one segment
    per wire instead of N, the same count up to rounding.
    """
    dtype = obstacles.dtype
    n = obstacles.shape[-2] - 1
    if straight:
        obstacles = obstacles[:, ::n]  # (M, 2, 2): the ends
        t = jnp.array([0.0, n], dtype)
    else:
        t = jnp.arange(n + 1, dtype=dtype)
    t0, t1 = t[:-1], t[1:]
    dt = t1 - t0  # 1 per step, or N
    ox, oy = obstacles[:, :-1, 0], obstacles[:, :-1, 1]  # (M, S) wire at knot j
    dx, dy = obstacles[:, 1:, 0] - ox, obstacles[:, 1:, 1] - oy  # D_j = (dx, dy, dt)
    ox1, oy1 = ox + dx, oy + dy
    wx, wy, wt = oy * t1 - t0 * oy1, t0 * ox1 - ox * t1, ox * oy1 - oy * ox1  # O_j x O_j+1
    s3 = jnp.concatenate([shift, -apex_k[:, None]], axis=1)  # (T, 3)
    nrm = jnp.cross(b, c)  # (T, 3)
    ub, uc = jnp.cross(b, s3), jnp.cross(c, s3)
    n_s = jnp.sum(nrm * s3, axis=1)

    def per_tri(v, i):
        return v[:, i, None, None]

    # Plane sides of P and Q, and b . (P x Q), c . (P x Q): (T, M, S).
    s_p = per_tri(nrm, 0) * ox + per_tri(nrm, 1) * oy + per_tri(nrm, 2) * t0 + n_s[:, None, None]
    s_q = s_p + per_tri(nrm, 0) * dx + per_tri(nrm, 1) * dy + per_tri(nrm, 2) * dt
    bm = (per_tri(b, 0) * wx + per_tri(b, 1) * wy + per_tri(b, 2) * wt
          + per_tri(ub, 0) * dx + per_tri(ub, 1) * dy + per_tri(ub, 2) * dt)
    cm = (per_tri(c, 0) * wx + per_tri(c, 1) * wy + per_tri(c, 2) * wt
          + per_tri(uc, 0) * dx + per_tri(uc, 1) * dy + per_tri(uc, 2) * dt)
    e1, e2, e3 = bm, s_q - s_p + cm - bm, -cm  # Plucker sides of edges AB, BC, CA
    through = ((e1 > 0) & (e2 > 0) & (e3 > 0)) | ((e1 < 0) & (e2 < 0) & (e3 < 0))
    pierce = (s_q > 0).astype(jnp.int32) - (s_p > 0).astype(jnp.int32)  # +1 up, -1 down
    return jnp.sum(jnp.where(through, pierce, 0), axis=-1).astype(dtype)


def fan_classes(way_p: jax.Array, way_k: jax.Array, obstacles: jax.Array, *,
                straight: bool = False) -> jax.Array:
    """H_ref of piecewise-linear space-time paths from their waypoints, without angles.

    way_p (B, W, 2), way_k (B, W) as for triangle_fan; obstacles (M, N+1, 2) -> (B, M). The loop
    "straight first -> last, then the path backwards" bounds the fan; its linking number with a
    wire is the signed count of wire segments piercing the fan. This equals homology.h_signature
    of the resampled path (same wire shift), at a fraction of the cost (no arctan2).
    straight: the wires are straight space-time segments (pierce_counts).
    """
    shift, apex_k, b, c = triangle_fan(way_p, way_k)
    batch, tri = shift.shape[:2]
    counts = pierce_counts(shift.reshape(-1, 2), apex_k.reshape(-1), b.reshape(-1, 3),
                            c.reshape(-1, 3), obstacles, straight=straight)
    return counts.reshape(batch, tri, -1).sum(1)
