"""Reference H-signatures of space-time paths around moving pedestrians (docs/h_signature.md).

A path tau is sampled at t_k = k dt, k = 0..T; pedestrian i is a wire sampled at the same times.
The reference path tau_ref is the straight constant-velocity line from tau's first to its last
point. For each pedestrian,

    h_i = (W_i(tau_ref) - W_i(tau)) / (2 pi),   W_i(x) = sum_k wrap(theta_{k+1} - theta_k),

with theta_k the angle of x_k - o_{i,k}. Between samples both path and wire are linear in t, so the
relative position is linear and the angle it sweeps over one step is exactly the wrapped difference
of its end angles: this equals the Gauss linking number of the loop "tau_ref, then tau backwards"
with the wire (the Biot-Savart H-signature of the reference planner) to floating-point precision.
h_i = 0 when tau passes pedestrian i on the same side as tau_ref, +1 / -1 otherwise. Worked sign
example: tau_ref from (0, 0) to (10, 0) passes above a static pedestrian at (5, -1); a path that
dips to y = -3 and passes below it has h = -1.

Degenerate cases (a path or the reference exactly through a pedestrian at the same instant, as in
every exact head-on encounter, or a pedestrian on the start) are resolved deterministically: the
pedestrian wires are displaced by WIRE_OFFSET metres to the right of the start-to-goal direction
before the angles are taken. The loop stays closed, nothing farther than WIRE_OFFSET from a
pedestrian changes class, and a pedestrian exactly on the straight line counts as passed with the
pedestrian on the right (h = 0 for the reference itself). Remaining measure-zero ties are handled
inside the angle sum (exactly anti-parallel steps sweep -pi, a zero relative position sweeps 0) and
the total is rounded to the nearest integer. Results are integers stored as floats, never NaN;
gradients are finite everywhere (and zero, since h is piecewise constant).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

#: Shift (m) of the pedestrian wires to the right of start-to-goal that resolves exact encounters.
WIRE_OFFSET = 1e-4
_TINY = 1e-12


def _swept_angle(rel: jax.Array) -> jax.Array:
    """Total wrapped angle swept by relative positions rel (..., T+1, 2) -> (...)."""
    a, b = rel[..., :-1, :], rel[..., 1:, :]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    norm2 = jnp.sum(a * a, -1) * jnp.sum(b * b, -1)
    zero = norm2 <= _TINY * _TINY
    antiparallel = (cross == 0.0) & (dot < 0.0) & ~zero
    # Double-where: arctan2 gets safe arguments where the angle is undefined (finite gradients).
    safe_cross = jnp.where(zero | antiparallel, 0.0, cross)
    safe_dot = jnp.where(zero | antiparallel, 1.0, dot)
    step = jnp.arctan2(safe_cross, safe_dot)
    step = jnp.where(antiparallel, -jnp.pi, jnp.where(zero, 0.0, step))
    return jnp.sum(step, axis=-1)


def reference_path(path: jax.Array) -> jax.Array:
    """Straight constant-velocity line from path[..., 0, :] to path[..., -1, :], same sampling.

    path: (..., T+1, 2) -> (..., T+1, 2).
    """
    steps = path.shape[-2] - 1
    start, end = path[..., :1, :], path[..., -1:, :]
    frac = jnp.linspace(0.0, 1.0, steps + 1, dtype=path.dtype)[:, None]
    return start + frac * (end - start)


def _right_normal(path: jax.Array) -> jax.Array:
    """Unit vector (..., 2) to the right of start-to-goal; -y when start and goal coincide."""
    d = path[..., -1, :] - path[..., 0, :]
    length = jnp.sqrt(jnp.sum(d * d, -1, keepdims=True))
    safe = jnp.where(length > 1e-9, length, 1.0)
    return jnp.where(length > 1e-9, jnp.stack([d[..., 1], -d[..., 0]], -1) / safe,
                     jnp.array([0.0, -1.0], path.dtype))


def h_signature(path: jax.Array, obstacles: jax.Array) -> jax.Array:
    """Reference H-signature of path with respect to each obstacle.

    path: (..., T+1, 2) positions at t_k = k dt; obstacles: (..., M, T+1, 2) at the same times
    (leading dimensions broadcast). Returns (..., M) floats in {..., -1, 0, 1, ...}.
    """
    path = jnp.asarray(path)
    obstacles = jnp.asarray(obstacles)
    dtype = jnp.result_type(path.dtype, obstacles.dtype, jnp.float32)
    path = path.astype(dtype)
    obstacles = obstacles.astype(dtype)
    wires = obstacles + WIRE_OFFSET * _right_normal(path)[..., None, None, :]
    ref = reference_path(path)
    w_ref = _swept_angle(ref[..., None, :, :] - wires)
    w_path = _swept_angle(path[..., None, :, :] - wires)
    return jnp.round((w_ref - w_path) / (2.0 * jnp.pi))


def relative_h(path: jax.Array, other: jax.Array, obstacles: jax.Array) -> jax.Array:
    """H-signature of path relative to another path instead of the straight line.

    path, other: (..., T+1, 2) sampled at the same times t_k = k dt (their ends may differ);
    obstacles: (..., M, T+1, 2). The loop is other forward, the segment at t = T from other's end
    to path's end, path backward, and the segment at t = 0 back to other's start; the result is
    its linking number with each wire, (..., M) integers as floats. Zero for every obstacle means
    path passes each pedestrian as other does, which is how a class is recognised across replans
    when the start moves: relative_h(path, reference_path(path)) == h_signature(path), and for
    shared ends relative_h(a, b) == h_signature(a) - h_signature(b). The same WIRE_OFFSET
    displacement as in h_signature resolves exact encounters.
    """
    path = jnp.asarray(path)
    other = jnp.asarray(other)
    obstacles = jnp.asarray(obstacles)
    dtype = jnp.result_type(path.dtype, other.dtype, obstacles.dtype, jnp.float32)
    path, other, obstacles = path.astype(dtype), other.astype(dtype), obstacles.astype(dtype)
    path, other = jnp.broadcast_arrays(path, other)
    wires = obstacles + WIRE_OFFSET * _right_normal(path)[..., None, None, :]
    loop = jnp.concatenate([other, path[..., ::-1, :], other[..., :1, :]], axis=-2)
    loop_wires = jnp.concatenate([wires, wires[..., ::-1, :], wires[..., :1, :]], axis=-2)
    return jnp.round(_swept_angle(loop[..., None, :, :] - loop_wires) / (2.0 * jnp.pi))


def shift_path(path: jax.Array, delay: jax.Array, dt: float) -> jax.Array:
    """path (..., T+1, 2) sampled at k dt, resampled at k dt + delay (s, >= 0); the last segment
    is extrapolated at its velocity. Used to compare a previous plan with a new one."""
    steps = path.shape[-2] - 1
    s = (jnp.arange(steps + 1, dtype=path.dtype) * dt + jnp.asarray(delay, path.dtype)[..., None]
         ) / dt
    i = jnp.clip(jnp.floor(s), 0, steps - 1).astype(jnp.int32)
    frac = (s - i)[..., None]
    a = jnp.take_along_axis(path, i[..., None], axis=-2)
    b = jnp.take_along_axis(path, i[..., None] + 1, axis=-2)
    return a + frac * (b - a)


def same_class(h_a: jax.Array, h_b: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """True where two H vectors (..., M) name the same class (equal after rounding).

    mask (..., M) bool: obstacles that count; masked entries are ignored.
    """
    equal = jnp.round(h_a) == jnp.round(h_b)
    if mask is not None:
        equal = equal | ~mask
    return jnp.all(equal, axis=-1)


#: class_keys packs KEY_DIGITS rounded H entries of KEY_BITS bits each into one int32 key
KEY_BITS = 5
KEY_DIGITS = 6
#: the largest |round(h_i)| a key holds exactly (a path passes a person once: h_i is 0 or +-1)
KEY_RANGE = 2 ** (KEY_BITS - 1) - 1


def class_keys(h: jax.Array, mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Integer keys of H vectors: two keys are equal iff same_class says the vectors are.

    h: (..., K, M) H vectors; mask: (..., M) bool obstacles that count (one mask for the K
    vectors). Returns (keys (..., K, ceil(M / KEY_DIGITS)) int32, exact (..., K) bool): each
    counted entry rounded, offset by KEY_RANGE and packed KEY_BITS bits a digit, masked entries
    as 0. exact is False where a counted entry is not finite or rounds beyond +-KEY_RANGE; the
    key of such a vector is not its class (callers treat it as matching nothing). Comparing
    ceil(M / 6) integers instead of M rounded floats is what makes first_of_class cheap.
    """
    r = jnp.round(h)
    counted = jnp.ones(r.shape, bool) if mask is None else jnp.broadcast_to(
        mask[..., None, :], r.shape)
    fits = jnp.isfinite(r) & (jnp.abs(r) <= KEY_RANGE)
    exact = jnp.all(fits | ~counted, axis=-1)
    digits = jnp.where(counted & fits, r, 0.0).astype(jnp.int32) + KEY_RANGE
    m = r.shape[-1]
    n_keys = -(-m // KEY_DIGITS)
    pad = n_keys * KEY_DIGITS - m
    digits = jnp.concatenate(
        [digits, jnp.full(digits.shape[:-1] + (pad,), KEY_RANGE, jnp.int32)], axis=-1)
    digits = digits.reshape(digits.shape[:-1] + (n_keys, KEY_DIGITS))
    weights = (2 ** (KEY_BITS * jnp.arange(KEY_DIGITS))).astype(jnp.int32)
    return jnp.sum(digits * weights, axis=-1), exact


def same_class_matrix_pairwise(h: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """same_class_matrix by its definition: same_class on every pair, entry by entry (K x K x M
    rounded comparisons). The planner uses same_class_matrix, which must equal this on finite
    H vectors; kept for tests and for timing the two (benchmarks/dedup.py)."""
    m = None if mask is None else mask[..., None, None, :]
    return same_class(h[..., :, None, :], h[..., None, :, :], m)


def _first_of(eq: jax.Array, valid: jax.Array) -> jax.Array:
    """(..., K) bool: valid entries with no earlier valid entry j < i where eq[i, j]."""
    k = eq.shape[-1]
    earlier = jnp.tril(jnp.ones((k, k), bool), -1)  # j < i
    return valid & ~jnp.any(eq & earlier & valid[..., None, :], axis=-1)


def first_of_class_pairwise(h: jax.Array, valid: jax.Array,
                            mask: jax.Array | None = None) -> jax.Array:
    """first_of_class on same_class_matrix_pairwise (the version before the keys)."""
    return _first_of(same_class_matrix_pairwise(h, mask), valid)


def same_class_matrix(h: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """(..., K, K) bool: [i, j] True where vectors i and j of h (..., K, M) name the same class
    (same_class, compared through class_keys; a vector whose key is not exact matches nothing,
    itself included, as a NaN entry does under same_class). mask (..., M): as class_keys."""
    keys, exact = class_keys(h, mask)
    eq = jnp.all(keys[..., :, None, :] == keys[..., None, :, :], axis=-1)
    return eq & exact[..., :, None] & exact[..., None, :]


def first_of_class(h: jax.Array, valid: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Fixed-size deduplication: marks the first valid member of each class.

    h: (K, M) H vectors; valid: (K,) bool; mask: (M,) bool obstacles that count.
    Returns (K,) bool, True for valid entries with no earlier valid entry of the same class
    (same_class_matrix).
    """
    return _first_of(same_class_matrix(h, mask), valid)
