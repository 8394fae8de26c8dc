"""Phase 5 of plan: the knot spline of each picked path, blended back towards the
piecewise-linear path until it is collision-free, within the speed limit and in its class.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import costs
from shine_jax.guidance.config import GuidanceConfig
from shine_jax.guidance.geometry import path_ok
from shine_jax.guidance.scene import Scene
from shine_jax.homology import first_of_class, h_signature, same_class

BLENDS = (1.0, 0.7, 0.4)  # spline weights tried, strongest first


@functools.lru_cache(maxsize=32)
def _smoothing_operator(n: int, dt: float, n_knots: int):
    """Maps (path (N+1, 2), v0) to the knot spline at every step: (N+1, N+1), (N+1,)."""
    knots = np.linspace(0.0, n, n_knots)
    lo = np.clip(np.floor(knots).astype(int), 0, n - 1)
    frac = knots - lo
    interp = np.zeros((n_knots, n + 1))
    interp[np.arange(n_knots), lo] += 1.0 - frac
    interp[np.arange(n_knots), lo + 1] += frac
    (pos, pos_v), _, _ = costs.cubic_spline_operator(knots * dt, np.arange(n + 1) * dt, True)
    return pos @ interp, pos_v


def smooth_candidates(sc: Scene, pwl, slot_ok, cfg: GuidanceConfig
            ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Phase 5: the spline, or failing that the strongest blend pwl + a (spline - pwl) that is
    collision-free and within the speed limit at every step (splines overshoot the speed of
    paths that run at v_max); then the class is checked with h_signature, falling back to pwl.
    pwl (K, N+1, 2), slot_ok (K,) -> final paths (K, N+1, 2) (the start where invalid), valid
    (K,) bool, h (K, M), alpha (K,)."""
    dtype, n, n_k = sc.start.dtype, cfg.horizon_steps, cfg.n_paths
    obstacles, check2, mask = sc.obstacles, sc.check2, sc.mask
    op, op_v = _smoothing_operator(n, float(cfg.dt), cfg.spline_knots)
    spline = (jnp.einsum("ij,kjd->kid", jnp.asarray(op, dtype), pwl)
              + jnp.asarray(op_v, dtype)[None, :, None] * sc.start_velocity)
    spline = spline.at[:, 0].set(pwl[:, 0]).at[:, -1].set(pwl[:, -1])
    alphas = jnp.asarray(BLENDS, dtype)
    blends = pwl[None] + alphas[:, None, None, None] * (spline - pwl)[None]  # (A, K, N+1, 2)
    blend_ok = path_ok(blends, obstacles, check2, cfg) & jnp.all(jnp.isfinite(blends), (-2, -1))
    first_ok = jnp.argmax(blend_ok, axis=0)  # strongest passing blend per path
    alpha = jnp.where(jnp.any(blend_ok, axis=0), alphas[first_ok], 0.0)
    smooth_path = pwl + alpha[:, None, None] * (spline - pwl)
    h_both = h_signature(jnp.concatenate([pwl, smooth_path]), obstacles) * sc.maskf
    h_pwl, h_smooth = h_both[:n_k], h_both[n_k:]
    alpha = jnp.where(same_class(h_smooth, h_pwl, mask), alpha, 0.0)
    final = pwl + alpha[:, None, None] * (spline - pwl)
    valid = slot_ok & path_ok(final, obstacles, check2, cfg)
    valid = first_of_class(h_pwl, valid, mask)  # guard against roadmap/h_signature ties
    final = jnp.where(valid[:, None, None], final, sc.start)
    return (final, valid, jnp.where(valid[:, None], h_pwl, 0.0), jnp.where(valid, alpha, 0.0))
