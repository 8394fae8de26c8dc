"""Phase 1 of plan: the roadmap's samples: counter-based uniforms, uniform draws in the
speed cones of start and goals, and seed draws beside the pedestrians that the straight
start-goal line passes closest (where homology classes split).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax.guidance.config import GuidanceConfig
from shine_jax.guidance.geometry import squared_norm
from shine_jax.guidance.scene import Scene

SEED_TURN = 0.5  # rad: a seed's direction from the wire is turned by up to this


def hashed_uniforms(key: jax.Array, size: int, dtype) -> jax.Array:
    """size uniforms in (0, 1) from key: a counter-based integer hash (lowbias32, applied twice)
    of the key's bits. jax.random's threefry is a loop on CPU (~0.3 ms for a few thousand
    numbers, a tenth of a plan); this is ~30 us and random enough for sampling."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    bits = jnp.asarray(key).reshape(-1).astype(jnp.uint32)

    def mix(x):
        x = (x ^ (x >> 16)) * jnp.uint32(0x7FEB352D)
        x = (x ^ (x >> 15)) * jnp.uint32(0x846CA68B)
        return x ^ (x >> 16)

    x = jnp.arange(size, dtype=jnp.uint32) * jnp.uint32(0x9E3779B9) + mix(bits[0])
    x = mix(mix(x) ^ bits[-1])
    return ((x >> 8).astype(dtype) + 0.5) * (1.0 / 16777216.0)


def _seed_draws(u, start, line_end, obstacles, plan_r, mask, n_peds: int):
    """Seed samples where homology classes split: beside the wires the straight line passes.

    u (Q, R, 3) uniforms (Q seeds of R draws); start, line_end (2,) m: the straight start-goal
    line at steps 0 and N; obstacles (M, N+1, 2); plan_r (M,) inflated radii; mask (M,). The
    seeds go to the (at most n_peds) unmasked pedestrians whose wires come closest to the line
    (clearance at the step of closest approach k*), Q // (2 P) per side for P such pedestrians:
    on the far side of the wire from the line (a class that passes that pedestrian the other
    way) and on the near side (the straight class, for where the line itself is blocked). A
    seed's draws, tried in order by the sampler, lie at steps k* + U(-1, 1) max(1, N // 3), at
    (1.1 + 1.4 U) plan_r from the wire, in the seed's direction turned by up to +-SEED_TURN;
    the first draw of a pedestrian's first seed per side is exactly at k*, 1.25 plan_r. The
    layout depends only on the unmasked pedestrians (extra masked slots change nothing).
    Returns positions (Q, R, 2), steps (Q, R) int32, usable (Q,) bool (False where no
    pedestrian is left: those slots keep uniform draws) and the pedestrian rank (Q,) int32,
    closest first; a pedestrian's far seeds come before its near ones.
    """
    dtype = obstacles.dtype
    n = obstacles.shape[1] - 1
    q, r = u.shape[0], u.shape[1]
    k_in = jnp.arange(1, n, dtype=dtype)
    line = start + (line_end - start) * (k_in / n)[:, None]  # (N-1, 2) at steps 1..N-1
    rel = line[None] - obstacles[:, 1:n]  # (M, N-1, 2): wire -> line
    dist2 = squared_norm(rel)
    k_star = jnp.argmin(dist2, axis=1)  # (M,) index into steps 1..N-1
    gap = jnp.sqrt(jnp.take_along_axis(dist2, k_star[:, None], 1)[:, 0]) - plan_r
    gap = jnp.where(mask, gap, jnp.inf)
    m = gap.shape[0]
    top_gap, which = jax.lax.top_k(-gap, min(n_peds, m))  # closest first
    n_real = jnp.maximum(jnp.sum(jnp.isfinite(top_gap)), 1)
    away = rel[which, k_star[which]]  # (P, 2)
    norm = jnp.sqrt(squared_norm(away))
    d = line_end - start
    left = jnp.stack([-d[1], d[0]]) / jnp.maximum(jnp.sqrt(squared_norm(d)), 1e-9)
    side = jnp.where((norm > 1e-6)[:, None], away / jnp.maximum(norm, 1e-9)[:, None], left)
    # Seed s: pedestrian rank s // (2 per_side); its first per_side seeds far (-side), then near.
    per_side = jnp.maximum(q // (2 * n_real), 1)
    slot = jnp.arange(q)
    rank = slot // (2 * per_side)
    usable = rank < n_real
    rank = jnp.minimum(rank, which.shape[0] - 1)
    within = slot % (2 * per_side)
    sign = jnp.where(within < per_side, -1.0, 1.0).astype(dtype)
    ped = which[rank]
    exact = ((within % per_side) == 0)[:, None] & (jnp.arange(r) == 0)[None]  # (Q, R)
    spread = max(1, n // 3)
    dk = jnp.where(exact, 0, jnp.round((2.0 * u[..., 0] - 1.0) * spread)).astype(jnp.int32)
    k = jnp.clip(k_star[ped][:, None] + 1 + dk, 1, n - 1)  # (Q, R) steps
    dist = plan_r[ped][:, None] * jnp.where(exact, 1.25, 1.1 + 1.4 * u[..., 1])
    turn = jnp.where(exact, 0.0, (2.0 * u[..., 2] - 1.0) * SEED_TURN)
    base = sign[:, None] * side[rank]  # (Q, 2)
    c, s_ = jnp.cos(turn), jnp.sin(turn)
    direction = jnp.stack([c * base[:, None, 0] - s_ * base[:, None, 1],
                           s_ * base[:, None, 0] + c * base[:, None, 1]], -1)  # (Q, R, 2)
    pos = obstacles[ped[:, None], k] + dist[..., None] * direction
    return pos, k.astype(jnp.int32), usable & jnp.isfinite(gap[ped]), rank.astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class Samples:
    """The roadmap's samples (S = n_samples) and the uniforms left for later phases.

    p (S, 2) m; k (S,) int32 and k_f (S,) float steps; active (S,) bool (a draw passed and the
    scene is plannable); n_seed, n_seed_partners: static counts; seed_on, seed_rank (n_seed,)
    (None without seeds, see _seed_draws); u_bridge (n_bridge_partners + 1, S) and u_pair
    (n_seed, n_seed) uniforms for the bridge partners.
    """

    p: jax.Array
    k: jax.Array
    k_f: jax.Array
    active: jax.Array
    n_seed: int
    n_seed_partners: int
    seed_on: jax.Array | None
    seed_rank: jax.Array | None
    u_bridge: jax.Array
    u_pair: jax.Array


def draw_samples(key: jax.Array, sc: Scene, cfg: GuidanceConfig) -> Samples:
    """Phase 1: one draw of uniforms for everything; the samples, each the first of its
    sample_retries draws that is collision-free and inside the speed cones of the start and a
    goal; the first n_seed slots draw beside the pedestrians nearest the straight line."""
    dtype = sc.start.dtype
    n, m = cfg.horizon_steps, sc.obstacles.shape[0]
    n_s, r, n_pb = cfg.n_samples, cfg.sample_retries, cfg.bridge_partners
    start, goals, goal_ok = sc.start, sc.goals, sc.goal_ok
    # Seeds: the first n_seed sample slots, beside the pedestrians nearest the straight line.
    n_seed = 2 * (int(cfg.seed_share * n_s) // 2) if cfg.seed_pedestrians > 0 and m > 0 else 0
    n_spb = min(cfg.seed_partners, max(n_seed - 1, 0))
    sizes = (n_s * r * 2, n_s * r, n_s * (n_pb + 1), n_seed * r * 3, n_seed * n_seed)
    u = hashed_uniforms(key, sum(sizes), dtype)
    u_xy, u_k, u_bridge, u_seed, u_pair = jnp.split(u, np.cumsum(sizes)[:-1])
    anchors = jnp.where(goal_ok[:, None], goals, start)
    lo = jnp.minimum(start, jnp.min(anchors, 0)) - cfg.sample_margin
    hi = jnp.maximum(start, jnp.max(anchors, 0)) + cfg.sample_margin
    draw_p = lo + u_xy.reshape(n_s, r, 2) * (hi - lo)
    draw_k = jnp.clip(1 + jnp.floor(u_k.reshape(n_s, r) * (n - 1)).astype(jnp.int32), 1, n - 1)
    seed_on = seed_rank = None
    if n_seed > 0:  # the seeds' draws replace the uniform ones of the first n_seed slots
        line_goal = jnp.argmin(jnp.where(goal_ok,
                                         jnp.sqrt(squared_norm(goals - start)) + sc.goal_costs,
                                         jnp.inf))
        seed_p, seed_k, seed_on, seed_rank = _seed_draws(
            u_seed.reshape(n_seed, r, 3), start, goals[line_goal], sc.obstacles, sc.plan_r,
            sc.mask, cfg.seed_pedestrians)
        draw_p = draw_p.at[:n_seed].set(jnp.where(seed_on[:, None, None], seed_p,
                                                  draw_p[:n_seed]))
        draw_k = draw_k.at[:n_seed].set(jnp.where(seed_on[:, None], seed_k, draw_k[:n_seed]))
    at_k = sc.obstacles[:, draw_k]  # (M, S, R, 2)
    draw_free = jnp.all(squared_norm(draw_p - at_k) >= sc.clear2[:, None, None], axis=0)
    vdt = cfg.max_velocity * cfg.dt
    from_start = squared_norm(draw_p - start) <= (vdt * draw_k) ** 2
    to_goal = jnp.any(goal_ok & (squared_norm(draw_p[..., None, :] - goals)
                                 <= (vdt * (n - draw_k))[..., None] ** 2), axis=-1)
    draw_good = draw_free & from_start & to_goal
    pick = jnp.argmax(draw_good, axis=1)
    sample_p = jnp.take_along_axis(draw_p, pick[:, None, None], axis=1)[:, 0]  # (S, 2)
    sample_k = jnp.take_along_axis(draw_k, pick[:, None], axis=1)[:, 0]  # (S,)
    return Samples(p=sample_p, k=sample_k, k_f=sample_k.astype(dtype),
                    active=jnp.any(draw_good, axis=1) & sc.plannable, n_seed=n_seed,
                    n_seed_partners=n_spb, seed_on=seed_on, seed_rank=seed_rank,
                    u_bridge=u_bridge.reshape(n_pb + 1, n_s), u_pair=u_pair)
