"""Heuristic path costs and consistency-aware selection (shine_jax.costs)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from shine_jax import costs
from shine_jax.homology import same_class

N, DT = 12, 0.4
length_jit = jax.jit(costs.path_length)
acc_jit = jax.jit(costs.acceleration_cost, static_argnames=("dt", "n_tau", "decay"))
acc_natural_jit = jax.jit(lambda p: costs.acceleration_cost(p, DT))
select_jit = jax.jit(costs.select_favouring)

coord = st.floats(-20.0, 20.0, allow_nan=False, width=32)
point = st.tuples(coord, coord)


def _line(a, b, n=N):
    frac = np.linspace(0.0, 1.0, n + 1)[:, None]
    return (np.asarray(a) + frac * (np.asarray(b) - np.asarray(a))).astype(np.float32)


# --- J_len ---------------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(point, point)
def test_length_of_straight_line_is_its_length(a, b):
    got = float(length_jit(jnp.asarray(_line(a, b))))
    assert got == pytest.approx(np.hypot(b[0] - a[0], b[1] - a[1]), rel=1e-5, abs=1e-4)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-np.pi, np.pi), point)
def test_length_is_rigid_motion_invariant(seed, angle, shift):
    path = np.random.default_rng(seed).normal(size=(N + 1, 2)).astype(np.float32)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]], np.float32)
    moved = path @ rot.T + np.asarray(shift, np.float32)
    want = np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))
    assert float(length_jit(jnp.asarray(moved))) == pytest.approx(want, rel=1e-4)


def test_length_gradient_is_finite_for_repeated_points():
    path = jnp.zeros((N + 1, 2))
    grad = jax.grad(costs.path_length)(path)
    assert np.all(np.isfinite(np.asarray(grad)))


# --- J_acc ---------------------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(point, point)
def test_acceleration_of_constant_velocity_is_zero(a, b):
    path = jnp.asarray(_line(a, b))
    v = (np.asarray(b) - np.asarray(a)) / (N * DT)
    clamped = float(acc_jit(path, DT, jnp.asarray(v, jnp.float32)))
    natural = float(acc_natural_jit(path))
    scale = 1e-5 * (1.0 + np.abs(np.asarray([a, b])).max())
    assert abs(clamped) < scale and abs(natural) < scale


def test_acceleration_matches_scipy_clamped_natural_spline():
    rng = np.random.default_rng(3)
    path = rng.normal(size=(N + 1, 2)).cumsum(0)
    v0 = rng.normal(size=2)
    t = np.arange(N + 1) * DT
    spline = CubicSpline(t, path, bc_type=((1, v0), (2, np.zeros(2))))
    tau = np.linspace(0.0, t[-1], costs.N_TAU)
    want = np.mean(costs.DECAY ** np.arange(costs.N_TAU)
                   * np.linalg.norm(spline(tau, 2), axis=-1))
    got = float(acc_jit(jnp.asarray(path, jnp.float32), DT, jnp.asarray(v0, jnp.float32)))
    assert got == pytest.approx(want, rel=1e-4)


def test_acceleration_is_positively_homogeneous_and_batched():
    rng = np.random.default_rng(4)
    paths = rng.normal(size=(3, N + 1, 2)).astype(np.float32)
    v0 = rng.normal(size=(3, 2)).astype(np.float32)
    one = np.asarray(acc_jit(jnp.asarray(paths), DT, jnp.asarray(v0)))
    two = np.asarray(acc_jit(jnp.asarray(2 * paths), DT, jnp.asarray(2 * v0)))
    each = [float(acc_jit(jnp.asarray(p), DT, jnp.asarray(v))) for p, v in zip(paths, v0,
                                                                                strict=True)]
    np.testing.assert_allclose(two, 2 * one, rtol=1e-4)
    np.testing.assert_allclose(one, each, rtol=1e-5)


def test_spline_operator_against_scipy():
    knots = np.array([0.0, 0.5, 1.5, 2.0, 3.0])
    tau = np.linspace(0.0, 3.0, 37)
    y = np.array([0.0, 1.0, -1.0, 0.5, 2.0])
    v0 = 0.7
    (p, pv), (v, vv), (a, av) = costs.cubic_spline_operator(knots, tau, True)
    ref = CubicSpline(knots, y, bc_type=((1, v0), (2, 0.0)))
    np.testing.assert_allclose(p @ y + pv * v0, ref(tau), atol=1e-10)
    np.testing.assert_allclose(v @ y + vv * v0, ref(tau, 1), atol=1e-10)
    np.testing.assert_allclose(a @ y + av * v0, ref(tau, 2), atol=1e-9)
    (p, _), _, (a, _) = costs.cubic_spline_operator(knots, tau, False)
    ref = CubicSpline(knots, y, bc_type="natural")
    np.testing.assert_allclose(p @ y, ref(tau), atol=1e-10)
    np.testing.assert_allclose(a @ y, ref(tau, 2), atol=1e-9)
    with pytest.raises(ValueError):
        costs.cubic_spline_operator([0.0, 0.0, 1.0], tau, True)


def test_mix_and_heuristics():
    path = jnp.asarray(np.random.default_rng(5).normal(size=(N + 1, 2)), jnp.float32)
    length, acc = costs.path_length(path), costs.acceleration_cost(path, DT)
    assert float(costs.heuristic("length", length, acc)) == float(length)
    assert float(costs.heuristic("acceleration", length, acc)) == float(acc)
    assert float(costs.heuristic("mix", length, acc)) == pytest.approx(float(length + acc))
    with pytest.raises(ValueError, match="unknown heuristic"):
        costs.heuristic("nope", length, acc)


# --- selection ---------------------------------------------------------------------------------

H = np.array([[0, 0], [1, 0], [0, -1], [1, -1]], np.float32)


def _favoured(valid, prev_h, prev_valid, h=H, mask=None):
    """The first valid candidate in the previous class (prev_h (M,)), where prev_valid."""
    same = same_class(jnp.asarray(h), jnp.asarray(prev_h, jnp.float32)[None],
                      None if mask is None else jnp.asarray(mask)[None])
    same = np.asarray(same) & np.asarray(valid, bool)
    return (np.arange(len(same)) == np.argmax(same)) & same.any() & bool(prev_valid)


def _select(c, valid, prev_h, prev_valid, consistency=1.33, h=H, mask=None):
    i, found = select_jit(jnp.asarray(c, jnp.float32), jnp.asarray(valid),
                          jnp.asarray(_favoured(valid, prev_h, prev_valid, h, mask)),
                          consistency=consistency)
    return int(i), bool(found)


def test_select_argmin_over_valid_only():
    assert _select([3.0, 1.0, 2.0, 0.5], [True, True, True, False], H[0], False) == (1, True)
    assert _select([3.0, 1.0, 2.0, 0.5], [False] * 4, H[0], False) == (0, False)


def test_select_consistency_favours_previous_class():
    c = [1.0, 1.2, 5.0, 5.0]
    assert _select(c, [True] * 4, H[1], True) == (1, True)  # 1.2 / 1.33 < 1.0
    assert _select(c, [True] * 4, H[1], False) == (0, True)  # no previous class
    assert _select([1.0, 1.4, 5.0, 5.0], [True] * 4, H[1], True) == (0, True)  # 1.4/1.33 > 1
    assert _select(c, [True, False, True, True], H[1], True) == (0, True)  # previous invalid
    assert _select(c, [True] * 4, np.array([5, 5]), True) == (0, True)  # class gone


def test_select_mask_and_nan_and_negative_costs():
    mask = jnp.array([True, False])  # ignore obstacle 1: rows 0 and 2 are then one class
    assert _select([1.0, 5.0, 1.2, 5.0], [True] * 4, H[2], True, mask=mask) == (0, True)
    assert _select([np.nan, 2.0, 3.0, 1.0], [True, True, True, False], H[0], False) == (1, True)
    assert _select([np.nan, np.nan, 1.0, 1.0], [True, True, False, False], H[0], False)[0] in (0, 1)
    # Negative costs: favouring multiplies, so the previous class still gains.
    assert _select([-1.0, -0.9, 0.0, 0.0], [True] * 4, H[1], True) == (1, True)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False, width=32), min_size=4, max_size=4),
       st.lists(st.booleans(), min_size=4, max_size=4), st.integers(0, 3), st.booleans(),
       st.floats(1.0, 2.0))
def test_select_properties(c, valid, prev, prev_valid, consistency):
    i, found = _select(c, valid, H[prev], prev_valid, consistency=consistency)
    assert found == any(valid)
    if not found:
        return
    assert valid[i]
    adjusted = list(c)
    if prev_valid and valid[prev]:
        adjusted[prev] = c[prev] / consistency if c[prev] >= 0 else c[prev] * consistency
    best = min(a for a, v in zip(adjusted, valid, strict=True) if v)
    assert adjusted[i] == pytest.approx(best)


def test_select_vmaps():
    c = jnp.asarray(np.random.default_rng(0).normal(size=(5, 4)), jnp.float32)
    valid = jnp.asarray(np.random.default_rng(1).random((5, 4)) > 0.3)
    idx, found = jax.vmap(lambda a, v: costs.select_favouring(a, v, jnp.zeros(4, bool)))(c, valid)
    for b in range(5):
        assert (int(idx[b]), bool(found[b])) == _select(np.asarray(c[b]), np.asarray(valid[b]),
                                                        np.zeros(2), False)
