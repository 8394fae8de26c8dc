"""Guidance planner: a space-time Visibility-PRM that returns paths in distinct homology classes.

Points are (x, y, k) with k the step index 0..N (t = k dt). The robot starts at k = 0; goals are
2-D points with costs, all at k = N; pedestrians are disks with N+1 predicted positions, linear in
time between steps, inflated by the robot radius (docs/reference.md, 'Guidance planner').

Algorithm (fixed shapes and capacities, no Python loops over samples or pedestrians):

1. Samples: n_samples points, x, y uniform in the bounding box of start and goals plus
   sample_margin, k uniform in 1..N-1. A draw is kept when it is collision-free at its step and
   inside the speed cones of the start and of some goal (|p - start| <= v_max k dt,
   |p - goal| <= v_max (N - k) dt); each sample takes the first of sample_retries draws that
   passes, or is dropped. Uniforms come from a counter-based hash of the key (see _uniforms).
   Seeds (not in the reference PRM; seed_pedestrians=0 turns them off): the first
   seed_share x n_samples slots draw beside the seed_pedestrians wires that come closest to the
   straight start-goal line, half on the far side of each wire from the line (where the class
   of that pedestrian flips) and half on the near side, at random steps around the closest
   approach and random distances (_seed_draws). Classes split at pedestrians, so uniform samples
   find them slowly: in a 12-pedestrian crowd most uniform samples lie where nothing splits.
2. Visibility of two space-time points: different steps, speed <= v_max and the straight segment
   clear of every inflated disk, checked exactly: on each step interval the relative motion is
   linear and its closest approach is the minimum of a quadratic in t. Checked in two vectorised
   rounds: every sample (and the start) against the start and the goals; then every sample
   against the first max_guards "shadow" samples (those that see neither) and its bridge partners.
3. Node rules in sample order: a sample that sees no guard and no goal becomes a guard (the start
   is a guard; a lax.scan over the shadow samples; shadow samples beyond max_guards are
   discarded); one that sees exactly two guards, lies strictly between them in time and meets the
   acceleration limit at itself (|dv| <= a_max * mean duration of its two legs) connects them;
   one that sees one earlier guard and a goal connects that guard to its best visible goal (least
   distance + goal cost among those meeting the acceleration limit); anything else is discarded.
   Class-aware replacement: connectors between the same guards whose guard-connector-guard
   sub-paths have the same H-signature form one class, of which the smoothest (least |dv|) is
   kept; classes are admitted in order of first appearance up to max_connectors. This equals the
   sequential replace-if-smoother rule, evaluated in parallel.
4. Candidates: (a) a beam search from the start over connectors, forward in time, up to max_hops
   connectors, beam_width partial and beam_width complete paths by polyline length + goal cost;
   (b) the straight start-goal segment; (c) bridges (not in the reference PRM; bridge_partners=0
   turns them off): start -> sample -> partner -> goal, where the sample sees the start, the
   partner is a random later sample that sees a goal, and the middle segment is visible; each
   seed also bridges to seed_partners random later seeds beside other pedestrians (so two seeds
   combine two flips). Sorted by cost and deduplicated by class (homology.first_of_class), the
   n_paths cheapest classes are kept (each by its cheapest member; candidate_order="longest" is
   the reference's sort instead), resampled at every step (exact: waypoints are at integer steps).
5. Smoothing: a cubic spline through spline_knots knots of the path (clamped to the start velocity,
   natural at the end), sampled at every step. The returned path is the strongest blend
   pwl + a (spline - pwl), a in (1, 0.7, 0.4, 0), that is collision-free at every step (distance
   >= radius + robot_radius from every unmasked obstacle at the same step), within the speed
   limit and in the class of the piecewise-linear path pwl (splines overshoot the speed of paths
   that run at v_max). It is checked again, and its h is homology.h_signature of the path.

Classes inside the roadmap are computed without angles: the loop "chord, then the path backwards"
is spanned by a fan of triangles, and its linking number with a wire is the signed number of wire
segments piercing the fan (_pierce_counts; equal to h_signature, see the tests). A searched path's
class is the sum of per-connector terms, so only 4 triangles per sample are ever tested.

Bad input, inside jit (never NaN in the outputs, which stay finite): a non-finite start, start
velocity, goal or goal cost, or an unmasked obstacle with a non-finite position or a non-finite or
negative radius gives status INVALID_INPUT and no valid path (masked obstacles' data is ignored,
and may be NaN padding). Goals inside an inflated obstacle at step N are unusable; if all are, the
status is GOAL_IN_COLLISION. A start inside an inflated obstacle gives START_IN_COLLISION. Unused
slots are copies of the start with valid False.

Approximations relative to the reference: the acceleration limit is checked at connectors and
bridge waypoints only (not where two connectors meet at a guard, nor against the start velocity);
sample draws outside the speed cones are redrawn rather than kept; guards and connectors have
fixed capacities and the beam may drop classes in large roadmaps.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_jax import costs
from shine_jax.homology import WIRE_OFFSET, first_of_class, h_signature, same_class

#: Status codes of GuidanceResult.status (a higher code wins when several apply).
STATUS_OK = 0
STATUS_NO_PATH = 1
STATUS_GOAL_IN_COLLISION = 2
STATUS_START_IN_COLLISION = 3
STATUS_INVALID_INPUT = 4
STATUS_NAMES = ("ok", "no_path", "goal_in_collision", "start_in_collision", "invalid_input")

#: GuidanceConfig.candidate_order values.
CANDIDATE_ORDERS = ("cheapest", "longest")
_SEED_TURN = 0.5  # rad: a seed's direction from the wire is turned by up to this
_SPEED_TOL = 1e-4  # relative slack of the speed check on returned paths
_BLENDS = (1.0, 0.7, 0.4)  # spline weights tried, strongest first


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    """Guidance planner settings; defaults: the closed-loop preset (docs/reference.md, 'Presets').

    Units: steps, seconds, metres. n_samples is the roadmap's sample budget; max_connectors,
    beam_width and max_hops bound the roadmap and the path search.
    """

    horizon_steps: int = 30  # N: the path has N+1 points
    dt: float = 0.2  # s per step
    n_samples: int = 64
    n_paths: int = 4  # K: classes returned
    max_velocity: float = 1.5  # m/s
    max_acceleration: float = 2.0  # m/s^2, checked at connectors
    robot_radius: float = 0.325  # m, added to every obstacle radius
    sample_margin: float = 2.0  # m around the bounding box of start and goals
    sample_retries: int = 8  # draws per sample before it is dropped
    spline_knots: int = 10
    max_guards: int = 4  # guards besides the start
    max_connectors: int = 16
    beam_width: int = 8
    max_hops: int = 3  # connectors per path
    bridge_partners: int = 1  # two-waypoint bridge paths per start-visible sample; 0: pure PRM
    clearance_margin: float = 1e-3  # m of extra inflation while planning (not when checking)
    #: Pedestrians (those whose wires come closest to the straight start-goal line) that get
    #: seed samples on both sides where the line passes them; 0: uniform samples only (the
    #: reference Visibility-PRM). The seeds take the first seed_share x n_samples sample slots.
    seed_pedestrians: int = 6
    seed_share: float = 0.75  #: share of n_samples given to seeds (split evenly per side)
    seed_partners: int = 4  #: bridges from each seed to random later seeds of other pedestrians
    #: Which member represents a class and which classes are kept: "cheapest" (each class by its
    #: cheapest candidate, the n_paths cheapest classes) or "longest" (the reference's candidate
    #: sort, 1000 x goal_cost - length ascending: each class by its longest candidate, classes in
    #: that order; see docs/reference_quirks.md).
    candidate_order: str = "cheapest"
    #: The straight start-goal segment is a candidate (the reference PRM has no such edge).
    direct_candidate: bool = True

    def __post_init__(self):
        if self.candidate_order not in CANDIDATE_ORDERS:
            raise ValueError(f"unknown candidate_order {self.candidate_order!r}; expected one of "
                             f"{CANDIDATE_ORDERS}")
        for name in ("horizon_steps", "n_samples", "n_paths", "sample_retries", "spline_knots",
                     "beam_width", "max_hops"):
            if getattr(self, name) < 1:
                raise ValueError(f"GuidanceConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.seed_share <= 1.0:
            raise ValueError(f"GuidanceConfig.seed_share must be in [0, 1], got {self.seed_share}")
        for name in ("seed_pedestrians", "seed_partners", "bridge_partners", "max_guards",
                     "max_connectors"):
            if getattr(self, name) < 0:
                raise ValueError(f"GuidanceConfig.{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def training(cls) -> GuidanceConfig:
        """Training-data preset (SHINE): N = 12, dt = 0.4 s, v_max = 3, a_max = 3.

        The human playing the robot is a point (robot_radius 0): callers pass the pedestrian
        radius 0.45 m as the obstacle radius, which covers both bodies.
        """
        return cls(horizon_steps=12, dt=0.4, n_samples=256, max_velocity=3.0,
                   max_acceleration=3.0, robot_radius=0.0)


#: The training-data preset, GuidanceConfig.training().
TRAINING = GuidanceConfig.training()


@struct.dataclass
class GuidanceResult:
    """Up to K = n_paths guidance paths in distinct classes, cheapest class first.

    paths (K, N+1, 2) m; valid (K,) bool; h (K, M) H_ref of each path (0 for masked obstacles and
    invalid slots); length (K,) J_len m; acceleration (K,) J_acc m/s^2; goal_index (K,) int32;
    goal_cost (K,); smoothing (K,) a in [0, 1]: the path is pwl + a (spline - pwl), 1 the full
    spline, 0 piecewise linear; smoothed (K,) bool a > 0; n_valid () int32;
    status () int32 (STATUS_*); n_classes () int32 distinct classes among all candidate paths
    (may exceed K); n_guards, n_connectors () int32 roadmap size.
    """

    paths: jax.Array
    valid: jax.Array
    h: jax.Array
    length: jax.Array
    acceleration: jax.Array
    goal_index: jax.Array
    goal_cost: jax.Array
    smoothed: jax.Array
    smoothing: jax.Array
    n_valid: jax.Array
    status: jax.Array
    n_classes: jax.Array
    n_guards: jax.Array
    n_connectors: jax.Array


# --- geometry -------------------------------------------------------------------------------------


def _sq(x: jax.Array) -> jax.Array:
    """Squared norm over a last axis of size 2 (written out: XLA then fuses it)."""
    return x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1]


def _segment_clear(pa, ka, pb, kb, obstacles, clear2):
    """True where the space-time segment (pa, ka) -> (pb, kb) avoids every inflated disk.

    pa, pb (..., 2) m; ka, kb (...) steps (any order); obstacles (M, N+1, 2); clear2 (M,) squared
    inflated radii (negative: ignored). Exact: on each step interval the relative motion r0 + t d,
    t in [0, 1], is linear; it enters the disk iff an end is inside or the closest approach is
    interior (0 < -r0.d < |d|^2) and within reach ((r0 x d)^2 < clear2 |d|^2), division-free.
    Returns (...) bool.
    """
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
    x1, y1 = x0 + dx, y0 + dy
    dd = dx * dx + dy * dy
    dot = x0 * dx + y0 * dy
    cross = x0 * dy - y0 * dx
    cc = clear2[:, None]
    inside = ((x0 * x0 + y0 * y0 < cc) | (x1 * x1 + y1 * y1 < cc)
              | ((dot < 0) & (dot + dd > 0) & (cross * cross < cc * dd)))
    in_span = (j >= jnp.minimum(ka, kb)) & (j < jnp.maximum(ka, kb))  # (..., N)
    return ~jnp.any(inside & in_span[..., None, :], axis=(-2, -1))


def _visible(pa, ka, pb, kb, obstacles, clear2, config: GuidanceConfig):
    """Space-time visibility: different steps, speed <= v_max and a clear segment. (...) bool."""
    dk = jnp.abs(jnp.asarray(kb - ka, obstacles.dtype))
    reach = config.max_velocity * config.dt * dk
    fast_ok = _sq(pb - pa) <= reach * reach
    return (dk > 0) & fast_ok & _segment_clear(pa, ka, pb, kb, obstacles, clear2)


def _uniforms(key: jax.Array, size: int, dtype) -> jax.Array:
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


def _first_true(flags: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
    """Indices of the first `size` True entries of flags (n,), in order, padded with 0; and
    which of them exist. (jnp.nonzero(size=...) compiles ~4x slower on CPU.)"""
    order = jnp.argsort(~flags, stable=True)
    if size > flags.shape[0]:
        order = jnp.concatenate([order, jnp.zeros((size - flags.shape[0],), order.dtype)])
    on = jnp.arange(size) < jnp.sum(flags)
    return jnp.where(on, order[:size], 0), on


def _seed_draws(u, start, line_end, obstacles, plan_r, mask, n_peds: int):
    """Seed samples where homology classes split: beside the wires the straight line passes.

    u (Q, R, 3) uniforms (Q seeds of R draws); start, line_end (2,) m: the straight start-goal
    line at steps 0 and N; obstacles (M, N+1, 2); plan_r (M,) inflated radii; mask (M,). The
    seeds go to the (at most n_peds) unmasked pedestrians whose wires come closest to the line
    (clearance at the step of closest approach k*), Q // (2 P) per side for P such pedestrians:
    on the far side of the wire from the line (a class that passes that pedestrian the other
    way) and on the near side (the straight class, for where the line itself is blocked). A
    seed's draws, tried in order by the sampler, lie at steps k* + U(-1, 1) max(1, N // 3), at
    (1.1 + 1.4 U) plan_r from the wire, in the seed's direction turned by up to +-_SEED_TURN;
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
    dist2 = _sq(rel)
    k_star = jnp.argmin(dist2, axis=1)  # (M,) index into steps 1..N-1
    gap = jnp.sqrt(jnp.take_along_axis(dist2, k_star[:, None], 1)[:, 0]) - plan_r
    gap = jnp.where(mask, gap, jnp.inf)
    m = gap.shape[0]
    top_gap, which = jax.lax.top_k(-gap, min(n_peds, m))  # closest first
    n_real = jnp.maximum(jnp.sum(jnp.isfinite(top_gap)), 1)
    away = rel[which, k_star[which]]  # (P, 2)
    norm = jnp.sqrt(_sq(away))
    d = line_end - start
    left = jnp.stack([-d[1], d[0]]) / jnp.maximum(jnp.sqrt(_sq(d)), 1e-9)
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
    turn = jnp.where(exact, 0.0, (2.0 * u[..., 2] - 1.0) * _SEED_TURN)
    base = sign[:, None] * side[rank]  # (Q, 2)
    c, s_ = jnp.cos(turn), jnp.sin(turn)
    direction = jnp.stack([c * base[:, None, 0] - s_ * base[:, None, 1],
                           s_ * base[:, None, 0] + c * base[:, None, 1]], -1)  # (Q, R, 2)
    pos = obstacles[ped[:, None], k] + dist[..., None] * direction
    return pos, k.astype(jnp.int32), usable & jnp.isfinite(gap[ped]), rank.astype(jnp.int32)


def _fan(way_p: jax.Array, way_k: jax.Array):
    """The fan of triangles (w_0, w_{i+1}, w_i) spanning a path's H_ref loop, apex-relative.

    way_p (..., W, 2) m and way_k (..., W) steps: waypoints in time order, first = start, last =
    end (trailing waypoints may repeat the last one exactly). Returns, per triangle (..., W-2):
    shift (..., W-2, 2) to add to wire positions (apex-relative, and displaced by
    homology.WIRE_OFFSET to the right of start-to-end, as h_signature does), apex step (..., W-2),
    and corners b = w_{i+1} - w_0, c = w_i - w_0 as (..., W-2, 3) in (x, y, k).
    """
    dtype = way_p.dtype
    d = way_p[..., -1, :] - way_p[..., 0, :]
    length = jnp.sqrt(_sq(d))[..., None]
    right = jnp.where(length > 1e-9, jnp.stack([d[..., 1], -d[..., 0]], -1)
                      / jnp.where(length > 1e-9, length, 1.0), jnp.array([0.0, -1.0], dtype))
    a_p, a_k = way_p[..., 0, :], way_k[..., 0]
    way = jnp.concatenate([way_p - a_p[..., None, :], (way_k - a_k[..., None])[..., None]], -1)
    tri = way.shape[-2] - 2
    shift = jnp.broadcast_to((WIRE_OFFSET * right - a_p)[..., None, :], way.shape[:-2] + (tri, 2))
    apex_k = jnp.broadcast_to(a_k[..., None], shift.shape[:-1])
    return shift, apex_k, way[..., 2:, :], way[..., 1:-1, :]


def _pierce_counts(shift, apex_k, b, c, obstacles):
    """Signed number of times each wire pierces each triangle: (T,) triangles -> (T, M).

    Triangles from _fan (flattened); obstacles (M, N+1, 2). Wire segment P -> Q (consecutive
    steps) pierces triangle (0, b, c) when its Plucker sides against the three edges agree and
    P and Q lie on opposite sides of the plane (half-open: a vertex on the plane counts as below);
    +1 in the direction of b x c. With the wire points O_j = (o_j, j) and the apex shift S,
    P = O_j + S, Q = O_{j+1} + S and P x Q = O_j x O_{j+1} + S x D_j (D_j = O_{j+1} - O_j), so
    b . (P x Q) = b . W_j + (b x S) . D_j: per triangle and step 16 multiply-adds.
    """
    dtype = obstacles.dtype
    n = obstacles.shape[-2] - 1
    j = jnp.arange(n, dtype=dtype)
    ox, oy = obstacles[:, :-1, 0], obstacles[:, :-1, 1]  # (M, N) wire at step j
    dx, dy = obstacles[:, 1:, 0] - ox, obstacles[:, 1:, 1] - oy  # D_j = (dx, dy, 1)
    ox1, oy1 = ox + dx, oy + dy
    wx, wy, wt = oy * (j + 1) - j * oy1, j * ox1 - ox * (j + 1), ox * oy1 - oy * ox1  # O_j x O_j+1
    s3 = jnp.concatenate([shift, -apex_k[:, None]], axis=1)  # (T, 3)
    nrm = jnp.cross(b, c)  # (T, 3)
    ub, uc = jnp.cross(b, s3), jnp.cross(c, s3)
    n_s = jnp.sum(nrm * s3, axis=1)

    def per_tri(v, i):
        return v[:, i, None, None]

    # Plane sides of P and Q, and b . (P x Q), c . (P x Q): (T, M, N).
    s_p = per_tri(nrm, 0) * ox + per_tri(nrm, 1) * oy + per_tri(nrm, 2) * j + n_s[:, None, None]
    s_q = s_p + per_tri(nrm, 0) * dx + per_tri(nrm, 1) * dy + per_tri(nrm, 2)
    bm = (per_tri(b, 0) * wx + per_tri(b, 1) * wy + per_tri(b, 2) * wt
          + per_tri(ub, 0) * dx + per_tri(ub, 1) * dy + per_tri(ub, 2))
    cm = (per_tri(c, 0) * wx + per_tri(c, 1) * wy + per_tri(c, 2) * wt
          + per_tri(uc, 0) * dx + per_tri(uc, 1) * dy + per_tri(uc, 2))
    e1, e2, e3 = bm, s_q - s_p + cm - bm, -cm  # Plucker sides of edges AB, BC, CA
    through = ((e1 > 0) & (e2 > 0) & (e3 > 0)) | ((e1 < 0) & (e2 < 0) & (e3 < 0))
    pierce = (s_q > 0).astype(jnp.int32) - (s_p > 0).astype(jnp.int32)  # +1 up, -1 down
    return jnp.sum(jnp.where(through, pierce, 0), axis=-1).astype(dtype)


def _fan_classes(way_p: jax.Array, way_k: jax.Array, obstacles: jax.Array) -> jax.Array:
    """H_ref of piecewise-linear space-time paths from their waypoints, without angles.

    way_p (B, W, 2), way_k (B, W) as for _fan; obstacles (M, N+1, 2) -> (B, M). The loop
    "straight first -> last, then the path backwards" bounds the fan; its linking number with a
    wire is the signed count of wire segments piercing the fan. This equals homology.h_signature
    of the resampled path (same wire shift), at a fraction of the cost (no arctan2).
    """
    shift, apex_k, b, c = _fan(way_p, way_k)
    batch, tri = shift.shape[:2]
    counts = _pierce_counts(shift.reshape(-1, 2), apex_k.reshape(-1), b.reshape(-1, 3),
                            c.reshape(-1, 3), obstacles)
    return counts.reshape(batch, tri, -1).sum(1)


def _resample(knot_k: jax.Array, knot_p: jax.Array, n: int) -> jax.Array:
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


def _path_ok(path, obstacles, clear2, config: GuidanceConfig):
    """Collision-free at every step and within the speed limit: path (..., N+1, 2) -> (...)."""
    d2 = _sq(path[..., None, :, :] - obstacles)  # (..., M, N+1)
    free = jnp.all(d2 >= clear2[:, None], axis=(-2, -1))
    step = config.max_velocity * config.dt * (1.0 + _SPEED_TOL)
    slow = jnp.all(_sq(jnp.diff(path, axis=-2)) <= step * step, axis=-1)
    return free & slow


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


# --- the planner, phase by phase -----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Scene:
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


def _prepare_scene(start, start_velocity, goals, goal_costs, obstacles, obstacle_radii,
                   obstacle_mask, cfg: GuidanceConfig) -> _Scene:
    """Casts plan's inputs to one float dtype, checks their shapes (ValueError) and sanitises
    them so that nothing non-finite enters the computation (see the module docstring)."""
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

    start_ok = jnp.all(_sq(start - obstacles[:, 0]) >= clear2)
    goal_ok = jnp.all(_sq(goals[:, None] - obstacles[None, :, n]) >= clear2, axis=1)  # (G,)
    goal_ok = goal_ok & input_ok
    return _Scene(start=start, start_velocity=start_velocity, goals=goals, goal_costs=goal_costs,
                  obstacles=obstacles, mask=mask, maskf=mask.astype(dtype), check2=check2,
                  plan_r=plan_r, clear2=clear2, input_ok=input_ok, start_ok=start_ok,
                  goal_ok=goal_ok, plannable=input_ok & start_ok & jnp.any(goal_ok))


@dataclasses.dataclass(frozen=True)
class _Samples:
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


def _sample(key: jax.Array, sc: _Scene, cfg: GuidanceConfig) -> _Samples:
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
    u = _uniforms(key, sum(sizes), dtype)
    u_xy, u_k, u_bridge, u_seed, u_pair = jnp.split(u, np.cumsum(sizes)[:-1])
    anchors = jnp.where(goal_ok[:, None], goals, start)
    lo = jnp.minimum(start, jnp.min(anchors, 0)) - cfg.sample_margin
    hi = jnp.maximum(start, jnp.max(anchors, 0)) + cfg.sample_margin
    draw_p = lo + u_xy.reshape(n_s, r, 2) * (hi - lo)
    draw_k = jnp.clip(1 + jnp.floor(u_k.reshape(n_s, r) * (n - 1)).astype(jnp.int32), 1, n - 1)
    seed_on = seed_rank = None
    if n_seed > 0:  # the seeds' draws replace the uniform ones of the first n_seed slots
        line_goal = jnp.argmin(jnp.where(goal_ok, jnp.sqrt(_sq(goals - start)) + sc.goal_costs,
                                         jnp.inf))
        seed_p, seed_k, seed_on, seed_rank = _seed_draws(
            u_seed.reshape(n_seed, r, 3), start, goals[line_goal], sc.obstacles, sc.plan_r,
            sc.mask, cfg.seed_pedestrians)
        draw_p = draw_p.at[:n_seed].set(jnp.where(seed_on[:, None, None], seed_p,
                                                  draw_p[:n_seed]))
        draw_k = draw_k.at[:n_seed].set(jnp.where(seed_on[:, None], seed_k, draw_k[:n_seed]))
    at_k = sc.obstacles[:, draw_k]  # (M, S, R, 2)
    draw_free = jnp.all(_sq(draw_p - at_k) >= sc.clear2[:, None, None], axis=0)
    vdt = cfg.max_velocity * cfg.dt
    from_start = _sq(draw_p - start) <= (vdt * draw_k) ** 2
    to_goal = jnp.any(goal_ok & (_sq(draw_p[..., None, :] - goals)
                                 <= (vdt * (n - draw_k))[..., None] ** 2), axis=-1)
    draw_good = draw_free & from_start & to_goal
    pick = jnp.argmax(draw_good, axis=1)
    sample_p = jnp.take_along_axis(draw_p, pick[:, None, None], axis=1)[:, 0]  # (S, 2)
    sample_k = jnp.take_along_axis(draw_k, pick[:, None], axis=1)[:, 0]  # (S,)
    return _Samples(p=sample_p, k=sample_k, k_f=sample_k.astype(dtype),
                    active=jnp.any(draw_good, axis=1) & sc.plannable, n_seed=n_seed,
                    n_seed_partners=n_spb, seed_on=seed_on, seed_rank=seed_rank,
                    u_bridge=u_bridge.reshape(n_pb + 1, n_s), u_pair=u_pair)


@dataclasses.dataclass(frozen=True)
class _Visibility:
    """Who sees whom. start (S,), goal (S, G), direct (G,) (the start to each goal), sees_goal
    (S,) bool; goal_dist (S, G) m; guard candidates cand_idx (Gc,) (the first max_guards shadow
    samples), cand_on (Gc,), cand (S, Gc) sample sees candidate; can_pair (S, S) bridgeable
    pairs, partner (S, Pb) each sample's random bridge partners, bridge (S, Pb) partner usable."""

    start: jax.Array
    goal: jax.Array
    direct: jax.Array
    sees_goal: jax.Array
    goal_dist: jax.Array
    cand_idx: jax.Array
    cand_on: jax.Array
    cand: jax.Array
    can_pair: jax.Array
    partner: jax.Array
    bridge: jax.Array


def _visibility(sc: _Scene, s: _Samples, cfg: GuidanceConfig) -> _Visibility:
    """Phase 2: visibility in two vectorised rounds: every sample (and the start) against the
    start and the goals; then every sample against the first max_guards shadow samples (those
    that see neither: possible guards) and its bridge partners (random later samples that see a
    goal, within the speed limit)."""
    dtype = sc.start.dtype
    n, n_s, n_gc = cfg.horizon_steps, cfg.n_samples, cfg.max_guards
    start, goals, obstacles, clear2 = sc.start, sc.goals, sc.obstacles, sc.clear2
    sample_p, k_s = s.p, s.k_f
    src_p = jnp.concatenate([sample_p, start[None]])  # (S+1, 2); row S is the start
    src_k = jnp.concatenate([k_s, jnp.zeros((1,), dtype)])
    dst_p = jnp.concatenate([start[None], goals])  # (1+G, 2); column 0 is the start
    dst_k = jnp.concatenate([jnp.zeros((1,), dtype), jnp.full(goals.shape[:1], float(n), dtype)])
    vis = _visible(src_p[:, None], src_k[:, None], dst_p[None], dst_k[None], obstacles, clear2,
                   cfg)
    vis_start = vis[:n_s, 0] & s.active & sc.start_ok  # (S,)
    vis_goal = vis[:n_s, 1:] & s.active[:, None] & sc.goal_ok[None]  # (S, G)
    vis_direct = vis[n_s, 1:] & sc.goal_ok & sc.plannable  # (G,)
    sees_goal = jnp.any(vis_goal, axis=1)
    goal_dist = jnp.sqrt(_sq(goals[None] - sample_p[:, None]))  # (S, G)

    shadow = s.active & ~vis_start & ~sees_goal
    cand_idx, cand_on = _first_true(shadow, n_gc)
    reach = cfg.max_velocity * cfg.dt * (k_s[None] - k_s[:, None])
    can_pair = (vis_start[:, None] & sees_goal[None] & (k_s[None] > k_s[:, None])
                & (_sq(sample_p[None] - sample_p[:, None]) <= reach * reach))  # (S, S)
    # Partner p of sample i: the allowed sample with the largest frac(u_j + w_ip), a random
    # rotation of one random order per row (cheap randomness: 2 S uniforms per partner).
    u_bridge = s.u_bridge
    score = jnp.mod(u_bridge[0][None, None, :] + u_bridge[1:, :, None].transpose(1, 0, 2), 1.0)
    partner = jnp.argmax(jnp.where(can_pair[:, None], score, -1.0), axis=-1)  # (S, Pb)
    partner_on = jnp.take_along_axis(can_pair, partner, axis=1)  # (S, Pb)
    dst2 = jnp.concatenate([jnp.broadcast_to(cand_idx, (n_s, n_gc)), partner], axis=1)
    vis2 = _visible(sample_p[:, None], s.k[:, None], sample_p[dst2], s.k[dst2],
                    obstacles, clear2, cfg) & s.active[:, None]  # (S, Gc + Pb)
    return _Visibility(start=vis_start, goal=vis_goal, direct=vis_direct, sees_goal=sees_goal,
                       goal_dist=goal_dist, cand_idx=cand_idx, cand_on=cand_on,
                       cand=vis2[:, :n_gc] & cand_on[None], can_pair=can_pair, partner=partner,
                       bridge=vis2[:, n_gc:] & partner_on)


def _velocity(p0, k0, p1, k1, dt: float) -> jax.Array:
    """Velocity (..., 2) m/s from (p0 (..., 2), step k0 (...)) to (p1, k1); at least a step."""
    return (p1 - p0) / (jnp.maximum(k1 - k0, 1.0) * dt)[..., None]


@dataclasses.dataclass(frozen=True)
class _Connectors:
    """Candidate connectors, one per sample (S,): cand bool (a connector by the node rules);
    g_from, c_to nodes (0 the start, j + 1 guard candidate j, goal_node = max_guards + 1 the
    goals); p_a (S, 2), k_a (S,) the from-guard; end_p (S, 2), end_k (S,) the far end (a guard or
    the best goal, best_goal (S,)); smooth (S,) |dv| m/s; edge_cost (S,) m (+ goal cost);
    goal_score (S, G) distance + goal cost; is_guard (Gc,) bool."""

    cand: jax.Array
    g_from: jax.Array
    c_to: jax.Array
    p_a: jax.Array
    k_a: jax.Array
    end_p: jax.Array
    end_k: jax.Array
    best_goal: jax.Array
    smooth: jax.Array
    edge_cost: jax.Array
    goal_score: jax.Array
    is_guard: jax.Array


def _node_rules(sc: _Scene, s: _Samples, vis: _Visibility, cfg: GuidanceConfig) -> _Connectors:
    """Phase 3: guards (shadow samples that see no earlier guard; a lax.scan in sample order)
    and connectors (samples that see two guards, or one earlier guard and a goal, within the
    acceleration limit); see the module docstring."""
    dtype = sc.start.dtype
    n, n_gc = cfg.horizon_steps, cfg.max_guards
    order = jnp.arange(cfg.n_samples)
    sample_p, k_s, cand_idx, cand_on = s.p, s.k_f, vis.cand_idx, vis.cand_on

    def guard_step(guard, j):
        seen = vis.cand[cand_idx[j]] & guard
        return guard.at[j].set(cand_on[j] & ~jnp.any(seen)), None

    is_guard, _ = jax.lax.scan(guard_step, jnp.zeros((n_gc,), bool), jnp.arange(n_gc),
                               unroll=True)
    # Nodes: 0 is the start, j + 1 guard candidate j. Each sample sees the guards made before it.
    node_p = jnp.concatenate([sc.start[None], sample_p[cand_idx]])
    node_k = jnp.concatenate([jnp.zeros((1,), dtype), k_s[cand_idx]])
    earlier = cand_idx[None] < order[:, None]
    seen = jnp.concatenate([vis.start[:, None], vis.cand & is_guard[None] & earlier], axis=1)
    n_seen = jnp.sum(seen, axis=1)
    idx = jnp.arange(n_gc + 1)
    first = jnp.argmax(seen, axis=1)
    second = jnp.argmax(seen & (idx[None] > first[:, None]), axis=1)
    swap = node_k[second] < node_k[first]  # order the two seen guards by time
    g_from = jnp.where((n_seen == 2) & swap, second, first)
    g_to = jnp.where(swap, first, second)
    k_a = node_k[g_from]
    p_a = node_p[g_from]
    a_lim = cfg.max_acceleration * 0.5 * cfg.dt  # |dv| <= a_max * (mean of the two durations)
    v_in = _velocity(p_a, k_a, sample_p, k_s, cfg.dt)
    # Guard -> connector -> guard.
    k_b = node_k[g_to]
    dv_gg = jnp.sqrt(_sq(_velocity(sample_p, k_s, node_p[g_to], k_b, cfg.dt) - v_in))
    two = (s.active & (n_seen == 2) & ~vis.sees_goal & (k_a < k_s) & (k_s < k_b)
           & (dv_gg <= a_lim * (k_b - k_a)))
    # Guard -> connector -> goal.
    v_goal = _velocity(sample_p[:, None], k_s[:, None], sc.goals[None], float(n),
                       cfg.dt)  # (S, G, 2)
    dv_goal = jnp.sqrt(_sq(v_goal - v_in[:, None]))
    goal_fits = vis.goal & (dv_goal <= (a_lim * (n - k_a))[:, None])
    goal_score = vis.goal_dist + sc.goal_costs[None]
    best_goal = jnp.argmin(jnp.where(goal_fits, goal_score, jnp.inf), axis=1)
    one = s.active & (n_seen == 1) & vis.sees_goal & (k_a < k_s) & jnp.any(goal_fits, axis=1)
    goal_node = n_gc + 1  # the "to" node of goal connectors
    end_p = jnp.where(two[:, None], node_p[g_to], sc.goals[best_goal])
    return _Connectors(
        cand=two | one, g_from=g_from, c_to=jnp.where(two, g_to, goal_node), p_a=p_a, k_a=k_a,
        end_p=end_p, end_k=jnp.where(two, k_b, float(n)), best_goal=best_goal,
        smooth=jnp.where(two, dv_gg, dv_goal[order, best_goal]),
        edge_cost=(jnp.sqrt(_sq(sample_p - p_a)) + jnp.sqrt(_sq(end_p - sample_p))
                   + jnp.where(two, 0.0, sc.goal_costs[best_goal])),
        goal_score=goal_score, is_guard=is_guard)


@dataclasses.dataclass(frozen=True)
class _Bridges:
    """Bridge candidates (B,): waypoints k (B, 4) steps, p (B, 4, 2) m (start, sample, partner,
    goal), ok (B,) bool, cost (B,) m (+ goal cost), goal (B,) goal index."""

    k: jax.Array
    p: jax.Array
    ok: jax.Array
    cost: jax.Array
    goal: jax.Array


def _bridges(sc: _Scene, s: _Samples, vis: _Visibility, con: _Connectors,
             cfg: GuidanceConfig) -> _Bridges:
    """Phase 3b: bridges start -> sample -> partner -> partner's best goal: the random partners,
    and each seed's seed_partners random later seeds beside other pedestrians (combining their
    two sides); within the acceleration limit at both waypoints."""
    n, n_pb, n_seed, n_spb = (cfg.horizon_steps, cfg.bridge_partners, s.n_seed,
                              s.n_seed_partners)
    sample_p, k_s, start, goals = s.p, s.k_f, sc.start, sc.goals
    b_from = jnp.repeat(jnp.arange(cfg.n_samples), n_pb)
    b_to = vis.partner.reshape(-1)
    bridge_on = vis.bridge.reshape(-1)
    if n_spb > 0:  # each seed: seed_partners random later seeds beside other pedestrians
        seeds = jnp.arange(n_seed)
        seed_on = s.active[:n_seed] & s.seed_on
        allowed = (vis.can_pair[:n_seed, :n_seed] & seed_on[:, None] & seed_on[None]
                   & (s.seed_rank[:, None] != s.seed_rank[None]))
        pair_score = jnp.where(allowed, s.u_pair.reshape(n_seed, n_seed), -1.0)
        top_score, s_to = jax.lax.top_k(pair_score, n_spb)  # (Q, n_spb)
        s_from, s_to = jnp.repeat(seeds, n_spb), s_to.reshape(-1)
        s_on = ((top_score.reshape(-1) >= 0)
                & _visible(sample_p[s_from], k_s[s_from], sample_p[s_to], k_s[s_to],
                           sc.obstacles, sc.clear2, cfg))
        b_from = jnp.concatenate([b_from, s_from])
        b_to = jnp.concatenate([b_to, s_to])
        bridge_on = jnp.concatenate([bridge_on, s_on])
    b_goal = jnp.argmin(jnp.where(vis.goal[b_to], con.goal_score[b_to], jnp.inf), axis=1)
    v1 = _velocity(start, 0.0, sample_p[b_from], k_s[b_from], cfg.dt)
    v2 = _velocity(sample_p[b_from], k_s[b_from], sample_p[b_to], k_s[b_to], cfg.dt)
    v3 = _velocity(sample_p[b_to], k_s[b_to], goals[b_goal], float(n), cfg.dt)
    a_lim = cfg.max_acceleration * 0.5 * cfg.dt
    ok = (bridge_on
          & (jnp.sqrt(_sq(v2 - v1)) <= a_lim * k_s[b_to])
          & (jnp.sqrt(_sq(v3 - v2)) <= a_lim * (n - k_s[b_from])))
    way_k = jnp.stack([jnp.zeros_like(k_s[b_from]), k_s[b_from], k_s[b_to],
                       jnp.full_like(k_s[b_to], float(n))], 1)
    way_p = jnp.stack([jnp.broadcast_to(start, (b_to.size, 2)), sample_p[b_from],
                       sample_p[b_to], goals[b_goal]], 1)
    cost = (jnp.sqrt(_sq(sample_p[b_from] - start))
            + jnp.sqrt(_sq(sample_p[b_to] - sample_p[b_from]))
            + vis.goal_dist[b_to, b_goal] + sc.goal_costs[b_goal])
    return _Bridges(k=way_k, p=way_p, ok=ok, cost=cost, goal=b_goal)


def _roadmap_classes(sc: _Scene, s: _Samples, con: _Connectors, br: _Bridges
                     ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Phase 3c: H-signatures in one fan computation (_pierce_counts): each connector's sub-path
    guard-connector-end against its chord (for the replacement rule), the triangle (start, end,
    guard) that adds the chord to a path's guard polygon (so a searched path's class is the sum
    over its connectors, as linking numbers add over loops that share chords), and the bridges.
    Returns h_sub (S, M), h_poly (S, M), h_bridge (B, M)."""
    dtype, m = sc.start.dtype, sc.obstacles.shape[0]
    cand, k_a, p_a = con.cand, con.k_a, con.p_a
    sub_k = jnp.where(cand[:, None], jnp.stack([k_a, s.k_f, con.end_k], 1),
                      jnp.array([0.0, 1.0, 2.0], dtype))
    sub_p = jnp.stack([p_a, s.p, con.end_p], 1)
    poly_k = jnp.where(cand[:, None], jnp.stack([jnp.zeros_like(k_a), k_a, con.end_k], 1),
                       jnp.array([0.0, 1.0, 2.0], dtype))
    poly_p = jnp.stack([jnp.broadcast_to(sc.start, p_a.shape), p_a, con.end_p], 1)
    fans = [_fan(sub_p, sub_k), _fan(poly_p, poly_k), _fan(br.p, br.k)]
    pierced = _pierce_counts(*(jnp.concatenate([f[i].reshape((-1,) + f[i].shape[2:])
                                                for f in fans]) for i in range(4)), sc.obstacles)
    splits = np.cumsum([f[1].size for f in fans])[:-1]
    h_sub, h_poly, h_bridge = (part.reshape(f[1].shape + (m,)).sum(1) * sc.maskf
                               for part, f in zip(jnp.split(pierced, splits), fans, strict=True))
    return h_sub, h_poly, h_bridge


@dataclasses.dataclass(frozen=True)
class _Roadmap:
    """The admitted connectors (C = max_connectors slots): on (C,) bool; from_node, to_node,
    goal (C,); cost (C,) m; h (C, M) class contribution to a searched path; p (C, 2), k (C,) the
    connector sample; end_p (C, 2), end_k (C,) its far end; goal_node the goals' node index."""

    on: jax.Array
    from_node: jax.Array
    to_node: jax.Array
    goal: jax.Array
    cost: jax.Array
    h: jax.Array
    p: jax.Array
    k: jax.Array
    end_p: jax.Array
    end_k: jax.Array
    goal_node: int


def _admit_connectors(sc: _Scene, s: _Samples, con: _Connectors, h_sub, h_poly,
                      cfg: GuidanceConfig) -> _Roadmap:
    """Phase 3d: class-aware replacement, in parallel: per (from, to, class) keep the smoothest
    (earliest on ties); classes admitted in order of first appearance up to max_connectors."""
    cand, g_from, c_to, smooth = con.cand, con.g_from, con.c_to, con.smooth
    order = jnp.arange(cfg.n_samples)
    same = (cand[:, None] & cand[None] & (g_from[:, None] == g_from[None])
            & (c_to[:, None] == c_to[None]) & same_class(h_sub[:, None], h_sub[None], sc.mask))
    better = ((smooth[None] < smooth[:, None])
              | ((smooth[None] == smooth[:, None]) & (order[None] < order[:, None])))
    best = cand & ~jnp.any(same & better, axis=1)
    leader = jnp.argmax(same, axis=1)
    is_leader = cand & (leader == order)
    admitted = is_leader & (jnp.cumsum(is_leader) <= cfg.max_connectors)
    keep = best & admitted[leader]
    slot, c_on = _first_true(keep, cfg.max_connectors)
    return _Roadmap(on=c_on, from_node=g_from[slot], to_node=c_to[slot],
                    goal=con.best_goal[slot], cost=con.edge_cost[slot],
                    h=(h_sub + h_poly)[slot], p=s.p[slot], k=s.k_f[slot],
                    end_p=con.end_p[slot], end_k=con.end_k[slot],
                    goal_node=cfg.max_guards + 1)


def _beam_search(rm: _Roadmap, cfg: GuidanceConfig) -> tuple[jax.Array, jax.Array]:
    """Phase 4a: beam search from the start over connectors, forward in time, up to max_hops
    connectors, beam_width partial and complete paths by cost. Returns the complete paths' cost
    (B,) (inf: none) and connector sequences (B, H) int32 (-1 after the last hop)."""
    dtype = rm.cost.dtype
    n_b, n_h, n_c = cfg.beam_width, cfg.max_hops, cfg.max_connectors
    c_on, c_from, c_to, c_cost = rm.on, rm.from_node, rm.to_node, rm.cost
    to_goal_c = c_to == rm.goal_node

    def beam_step(carry, depth):
        cur, cost, seq, done_cost, done_seq = carry
        ext = jnp.isfinite(cost)[:, None] & c_on[None] & (c_from[None] == cur[:, None])  # (B, C)
        new_cost = cost[:, None] + c_cost[None]
        new_seq = jnp.where(jnp.arange(n_h) == depth, jnp.arange(n_c)[None, :, None],
                            seq[:, None]).reshape(n_b * n_c, n_h)
        fin = jnp.where(ext & to_goal_c[None], new_cost, jnp.inf).reshape(-1)
        pool = jnp.concatenate([done_cost, fin])
        top = jax.lax.top_k(-pool, n_b)[1]
        done_cost, done_seq = pool[top], jnp.concatenate([done_seq, new_seq])[top]
        part = jnp.where(ext & ~to_goal_c[None], new_cost, jnp.inf).reshape(-1)
        top = jax.lax.top_k(-part, n_b)[1]
        return (c_to[top % n_c], part[top], new_seq[top], done_cost, done_seq), None

    init = (jnp.zeros((n_b,), c_to.dtype),
            jnp.full((n_b,), jnp.inf, dtype).at[0].set(0.0),
            jnp.full((n_b, n_h), -1, jnp.int32),
            jnp.full((n_b,), jnp.inf, dtype),
            jnp.full((n_b, n_h), -1, jnp.int32))
    (_, _, _, done_cost, done_seq), _ = jax.lax.scan(beam_step, init, jnp.arange(n_h),
                                                      unroll=True)
    return done_cost, done_seq


@dataclasses.dataclass(frozen=True)
class _Candidates:
    """All candidate paths (Q = 1 + beam_width + bridges: the straight segment, the searched
    paths, the bridges) as waypoints k (Q, W) steps, p (Q, W, 2) m (start, ..., goal; trailing
    repeats of the goal); ok (Q,) bool, cost (Q,), goal (Q,) int32, h (Q, M) H_ref."""

    k: jax.Array
    p: jax.Array
    ok: jax.Array
    cost: jax.Array
    goal: jax.Array
    h: jax.Array


def _pad_waypoints(way_k, way_p, width: int):
    """Pads waypoints (B, W), (B, W, 2) to width by repeating the last one."""
    extra = width - way_k.shape[1]
    return (jnp.concatenate([way_k, jnp.repeat(way_k[:, -1:], extra, 1)], 1),
            jnp.concatenate([way_p, jnp.repeat(way_p[:, -1:], extra, 1)], 1))


def _candidates(sc: _Scene, vis: _Visibility, rm: _Roadmap, br: _Bridges, h_bridge, done_cost,
                done_seq, cfg: GuidanceConfig) -> _Candidates:
    """Phase 4b: the candidates as waypoints: the searched paths (start, then (connector, end)
    per hop), the straight start-goal segment (to its cheapest visible goal) and the bridges
    (h_bridge (B, M) their classes)."""
    dtype, m = sc.start.dtype, sc.obstacles.shape[0]
    n, n_b, n_h = cfg.horizon_steps, cfg.beam_width, cfg.max_hops
    start, goals, goal_costs = sc.start, sc.goals, sc.goal_costs
    c_k, c_p, c_end_k, c_end_p = rm.k, rm.p, rm.end_k, rm.end_p
    used = done_seq >= 0  # (B, H), a prefix of each row
    last = done_seq[jnp.arange(n_b), jnp.maximum(jnp.sum(used, axis=1) - 1, 0)]
    hop = jnp.where(used, done_seq, 0)
    mid_k = jnp.where(used, c_k[hop], c_end_k[last][:, None])  # unused hops repeat the end
    mid_p = jnp.where(used[..., None], c_p[hop], c_end_p[last][:, None])
    end_k_h = jnp.where(used, c_end_k[hop], c_end_k[last][:, None])
    end_p_h = jnp.where(used[..., None], c_end_p[hop], c_end_p[last][:, None])
    search_k = jnp.concatenate([jnp.zeros((n_b, 1), dtype),
                                jnp.stack([mid_k, end_k_h], -1).reshape(n_b, -1)], 1)
    search_p = jnp.concatenate([jnp.broadcast_to(start, (n_b, 1, 2)),
                                jnp.stack([mid_p, end_p_h], -2).reshape(n_b, -1, 2)], 1)
    search_ok = jnp.isfinite(done_cost)
    h_search = jnp.sum(jnp.where(used[..., None], rm.h[hop], 0.0), axis=1)  # (B, M)
    search_goal = rm.goal[last]
    # The straight start-goal segment.
    direct_score = jnp.sqrt(_sq(goals - start)) + goal_costs
    direct_goal = jnp.argmin(jnp.where(vis.direct, direct_score, jnp.inf))

    width = max(2 * n_h + 1, 4)
    direct_k = jnp.array([[0.0, float(n)]], dtype)
    direct_p = jnp.stack([start, goals[direct_goal]])[None]
    parts = [_pad_waypoints(direct_k, direct_p, width), _pad_waypoints(search_k, search_p, width),
             _pad_waypoints(br.k, br.p, width)]
    direct_ok = jnp.any(vis.direct) & cfg.direct_candidate
    return _Candidates(
        k=jnp.concatenate([p[0] for p in parts]), p=jnp.concatenate([p[1] for p in parts]),
        ok=jnp.concatenate([direct_ok[None], search_ok, br.ok]) & sc.plannable,
        cost=jnp.concatenate([direct_score[direct_goal][None],
                              jnp.where(search_ok, done_cost, 0.0), br.cost]),
        goal=jnp.concatenate([direct_goal[None], search_goal, br.goal]).astype(jnp.int32),
        h=jnp.concatenate([jnp.zeros((1, m), dtype), h_search, h_bridge]))  # straight: 0


def _pick_classes(sc: _Scene, cands: _Candidates, cfg: GuidanceConfig
                  ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Phase 4c: sort the candidates (candidate_order), deduplicate by class and keep the
    n_paths first classes, each by its first member, resampled at every step. Returns pwl
    (K, N+1, 2), slot_ok (K,) bool, goal_index (K,) int32 and rep (Q,) bool, the class
    representatives among all candidates."""
    if cfg.candidate_order == "longest":  # the reference: 1000 x goal cost - length, ascending
        cand_len = jnp.sum(jnp.sqrt(_sq(jnp.diff(cands.p, axis=1))), axis=1)
        sort_key = 1000.0 * sc.goal_costs[cands.goal] - cand_len
    else:
        sort_key = cands.cost
    rank = jnp.argsort(jnp.where(cands.ok, sort_key, jnp.inf))
    rep = first_of_class(cands.h[rank], cands.ok[rank], sc.mask)
    pick, slot_ok = _first_true(rep, cfg.n_paths)
    chosen = rank[pick]
    slot_ok = slot_ok & cands.ok[chosen]
    pwl = jax.vmap(_resample, in_axes=(0, 0, None))(cands.k[chosen], cands.p[chosen],
                                                    cfg.horizon_steps)
    return pwl, slot_ok, cands.goal[chosen], rep


def _smooth(sc: _Scene, pwl, slot_ok, cfg: GuidanceConfig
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
    alphas = jnp.asarray(_BLENDS, dtype)
    blends = pwl[None] + alphas[:, None, None, None] * (spline - pwl)[None]  # (A, K, N+1, 2)
    blend_ok = _path_ok(blends, obstacles, check2, cfg) & jnp.all(jnp.isfinite(blends), (-2, -1))
    first_ok = jnp.argmax(blend_ok, axis=0)  # strongest passing blend per path
    alpha = jnp.where(jnp.any(blend_ok, axis=0), alphas[first_ok], 0.0)
    smooth_path = pwl + alpha[:, None, None] * (spline - pwl)
    h_both = h_signature(jnp.concatenate([pwl, smooth_path]), obstacles) * sc.maskf
    h_pwl, h_smooth = h_both[:n_k], h_both[n_k:]
    alpha = jnp.where(same_class(h_smooth, h_pwl, mask), alpha, 0.0)
    final = pwl + alpha[:, None, None] * (spline - pwl)
    valid = slot_ok & _path_ok(final, obstacles, check2, cfg)
    valid = first_of_class(h_pwl, valid, mask)  # guard against roadmap/h_signature ties
    final = jnp.where(valid[:, None, None], final, sc.start)
    return (final, valid, jnp.where(valid[:, None], h_pwl, 0.0), jnp.where(valid, alpha, 0.0))


def _status(sc: _Scene, n_valid: jax.Array) -> jax.Array:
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
    jit with static_argnames="config"; vmap over scenes. See the module docstring for the
    algorithm (its numbered phases are the private functions called here) and the handling of
    bad input.
    """
    cfg = config
    sc = _prepare_scene(start, start_velocity, goals, goal_costs, obstacles, obstacle_radii,
                        obstacle_mask, cfg)
    samples = _sample(key, sc, cfg)
    vis = _visibility(sc, samples, cfg)
    con = _node_rules(sc, samples, vis, cfg)
    br = _bridges(sc, samples, vis, con, cfg)
    h_sub, h_poly, h_bridge = _roadmap_classes(sc, samples, con, br)
    rm = _admit_connectors(sc, samples, con, h_sub, h_poly, cfg)
    done_cost, done_seq = _beam_search(rm, cfg)
    cands = _candidates(sc, vis, rm, br, h_bridge, done_cost, done_seq, cfg)
    pwl, slot_ok, goal_index, rep = _pick_classes(sc, cands, cfg)
    final, valid, h_final, alpha = _smooth(sc, pwl, slot_ok, cfg)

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
        status=_status(sc, n_valid),
        n_classes=jnp.sum(rep).astype(jnp.int32),
        n_guards=((sc.start_ok & sc.plannable).astype(jnp.int32)
                  + jnp.sum(con.is_guard).astype(jnp.int32)),
        n_connectors=jnp.sum(rm.on).astype(jnp.int32),
    )


def path_clear(path: jax.Array, obstacles: jax.Array, obstacle_radii: jax.Array,
               config: GuidanceConfig, obstacle_mask: jax.Array | None = None) -> jax.Array:
    """plan's acceptance test for any path (N+1, 2): finite, at least radius + robot_radius from
    every unmasked obstacle (M, N+1, 2) at every step, and within the speed limit. () bool."""
    mask = (jnp.ones(obstacles.shape[0], bool) if obstacle_mask is None
            else jnp.asarray(obstacle_mask, bool))
    radius = jnp.where(mask, obstacle_radii, 0.0) + config.robot_radius
    check2 = jnp.where(mask, radius * radius, -1.0)
    obstacles = jnp.where(mask[:, None, None], obstacles, 0.0)
    return _path_ok(path, obstacles, check2, config) & jnp.all(jnp.isfinite(path))


def with_path(result: GuidanceResult, path: jax.Array, h: jax.Array, start_velocity: jax.Array,
              config: GuidanceConfig, insert: jax.Array) -> tuple[GuidanceResult, jax.Array]:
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
