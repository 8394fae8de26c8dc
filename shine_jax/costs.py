"""Heuristic path costs (J_len, J_acc, J_mix) and the consistency-aware class selection.

Paths are sampled at t_k = k dt, k = 0..N, shape (..., N+1, 2) in metres. Following the reference
(docs/reference.md, 'Heuristic costs and selection'), the acceleration cost is taken along a cubic
spline through the path samples, at N_tau = 100 evenly spaced times over [0, N dt]:

    J_len = sum_k |p_{k+1} - p_k|,  J_acc = (1/N_tau) sum_i 0.95^i |a(t_i)|,  J_mix = J_len + J_acc.

The spline is clamped to the robot's start velocity when one is given (as the guidance spline is),
natural otherwise; it is a fixed linear map of the samples, built once per shape in NumPy.
`select_favouring` is the argmin over candidate costs with the previously selected class favoured
by the consistency factor. Everything is pure and jit/vmap-able; shapes and options are static.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax.numerics import norm

#: J_acc's spline samples and discount (docs/reference.md, 'Heuristic costs and selection').
N_TAU = 100
DECAY = 0.95


# --- cubic splines as linear maps ----------------------------------------------------------------


def cubic_spline_operator(knot_times, eval_times, clamped_start: bool):
    """Linear maps from knot values to an interpolating cubic spline and its derivatives.

    knot_times (n,) strictly increasing (s), n >= 2; eval_times (E,) inside [t_0, t_{n-1}] (s).
    The spline is natural at the end (S'' = 0); at the start it is clamped (S' = v0) or natural.
    Returns NumPy float64 ((P, p), (V, v), (A, a)) with P, V, A (E, n) and p, v, a (E,) such that
    position = P @ y + p * v0, velocity = V @ y + v * v0, acceleration = A @ y + a * v0 (v0 is
    ignored, i.e. the vectors are 0, when clamped_start is False).
    """
    t = np.asarray(knot_times, np.float64)
    tau = np.asarray(eval_times, np.float64)
    n = t.size
    if n < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("knot_times must be strictly increasing with at least 2 knots")
    h = np.diff(t)
    # Unknowns: the spline's slopes d at the knots; L d = R y + c v0.
    lhs, rhs, c = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
    if clamped_start:
        lhs[0, 0], c[0] = 1.0, 1.0
    else:  # S''(t_0) = 6 (y1 - y0) / h0^2 - (4 d0 + 2 d1) / h0 = 0
        lhs[0, 0], lhs[0, 1] = 4.0 / h[0], 2.0 / h[0]
        rhs[0, 0], rhs[0, 1] = -6.0 / h[0] ** 2, 6.0 / h[0] ** 2
    for j in range(1, n - 1):  # second derivative continuous at interior knots
        hl, hr = h[j - 1], h[j]
        lhs[j, j - 1], lhs[j, j], lhs[j, j + 1] = 2.0 / hl, 4.0 / hl + 4.0 / hr, 2.0 / hr
        rhs[j, j - 1] = -6.0 / hl**2
        rhs[j, j] = 6.0 / hl**2 - 6.0 / hr**2
        rhs[j, j + 1] = 6.0 / hr**2
    hl = h[-1]  # S''(t_{n-1}) = -6 (y_{n-1} - y_{n-2}) / h^2 + (2 d_{n-2} + 4 d_{n-1}) / h = 0
    lhs[n - 1, n - 2], lhs[n - 1, n - 1] = 2.0 / hl, 4.0 / hl
    rhs[n - 1, n - 2], rhs[n - 1, n - 1] = -6.0 / hl**2, 6.0 / hl**2
    inv = np.linalg.inv(lhs)
    slope_y, slope_v = inv @ rhs, inv @ c

    seg = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, n - 2)
    hs = h[seg]
    s = np.clip((tau - t[seg]) / hs, 0.0, 1.0)
    # Hermite basis and its s-derivatives: (y_j, slope_j * h, y_{j+1}, slope_{j+1} * h).
    basis = [
        (2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2),
        (6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s),
        (12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2),
    ]
    rows = np.arange(tau.size)
    out = []
    for order, (b0, b1, b2, b3) in enumerate(basis):
        scale = hs**-order  # d/dt = (1/h) d/ds
        value = np.zeros((tau.size, n))
        slope = np.zeros((tau.size, n))
        value[rows, seg] += b0 * scale
        value[rows, seg + 1] += b2 * scale
        slope[rows, seg] += b1 * hs * scale
        slope[rows, seg + 1] += b3 * hs * scale
        op = value + slope @ slope_y
        vec = slope @ slope_v if clamped_start else np.zeros(tau.size)
        out.append((op, vec))
    return tuple(out)


@functools.lru_cache(maxsize=64)
def _acc_operator(n_points: int, dt: float, n_tau: int, clamped: bool):
    times = np.arange(n_points) * dt
    tau = np.linspace(0.0, times[-1], n_tau)
    _, _, (acc, acc_v) = cubic_spline_operator(times, tau, clamped)
    return acc, acc_v


# --- costs ---------------------------------------------------------------------------------------


def path_length(path: jax.Array) -> jax.Array:
    """J_len: polyline length (m) of path (..., N+1, 2) -> (...)."""
    return jnp.sum(norm(jnp.diff(path, axis=-2)), axis=-1)


def acceleration_cost(path: jax.Array, dt: float, start_velocity: jax.Array | None = None, *,
                      n_tau: int = N_TAU, decay: float = DECAY) -> jax.Array:
    """J_acc (m/s^2): (1/n_tau) sum_i decay^i |a(t_i)| along the cubic spline through path.

    path (..., N+1, 2) at t_k = k dt (s); start_velocity (..., 2) m/s clamps the spline's start
    (natural start when None). Returns (...). Constant-velocity paths give 0 (to rounding).
    """
    path = jnp.asarray(path)
    acc_op, acc_v = _acc_operator(path.shape[-2], float(dt), int(n_tau), start_velocity is not None)
    acc = jnp.einsum("en,...nd->...ed", jnp.asarray(acc_op, path.dtype), path)
    if start_velocity is not None:
        v0 = jnp.asarray(start_velocity, path.dtype)
        acc = acc + jnp.asarray(acc_v, path.dtype)[:, None] * v0[..., None, :]
    weights = jnp.asarray(decay ** np.arange(n_tau) / n_tau, path.dtype)
    return jnp.sum(weights * norm(acc), axis=-1)


#: Heuristic costs of Table I by name, from per-path J_len and J_acc.
HEURISTICS = ("length", "acceleration", "mix")


def heuristic(name: str, length: jax.Array, acceleration: jax.Array) -> jax.Array:
    """J_len ("length"), J_acc ("acceleration") or J_mix ("mix") from precomputed terms."""
    if name == "length":
        return length
    if name == "acceleration":
        return acceleration
    if name == "mix":
        return length + acceleration
    raise ValueError(f"unknown heuristic cost {name!r}; expected one of {HEURISTICS}")


# --- selection -----------------------------------------------------------------------------------


def select_favouring(costs: jax.Array, valid: jax.Array, favoured: jax.Array, *,
                     consistency: float = 1.33) -> tuple[jax.Array, jax.Array]:
    """argmin of costs (K,) over valid (K,) candidates, with the favoured (K,) ones (the previous
    class) having their cost divided by `consistency` (multiplied when the cost is negative).
    NaN costs rank last. Returns (index, found): index () int32 always names a valid slot when
    found; found is False (index 0) when no candidate is valid.
    """
    costs = jnp.asarray(costs)
    valid = jnp.asarray(valid, bool)
    better = jnp.where(costs >= 0, costs / consistency, costs * consistency)
    adjusted = jnp.where(jnp.asarray(favoured, bool) & valid, better, costs)
    key = jnp.where(valid & ~jnp.isnan(adjusted), adjusted, jnp.inf)
    finite = jnp.any(key < jnp.inf)
    index = jnp.where(finite, jnp.argmin(key), jnp.argmax(valid))
    return index.astype(jnp.int32), jnp.any(valid)
