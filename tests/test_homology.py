"""H-signatures against an independent Gauss linking integral, and their properties."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shine_jax.homology import (
    class_keys,
    first_of_class,
    first_of_class_pairwise,
    h_signature,
    reference_path,
    relative_h,
    same_class,
    same_class_matrix,
    same_class_matrix_pairwise,
    shift_path,
)

h_jit = jax.jit(h_signature)


# --- independent reference: Gauss linking number of closed space-time polygons ------------------


def _segment_pair_linking(a1, a2, b1, b2):
    """Gauss double integral over two straight segments (closed form, Klenin & Langowski 2000).

    a1, a2, b1, b2: (..., 3) float64. Returns (...,) the contribution / (4 pi).
    """
    r13, r14, r23, r24 = b1 - a1, b2 - a1, b1 - a2, b2 - a2
    normals = [np.cross(r13, r14), np.cross(r14, r24), np.cross(r24, r23), np.cross(r23, r13)]
    normals = [n / np.linalg.norm(n, axis=-1, keepdims=True) for n in normals]
    omega = sum(np.arcsin(np.clip(np.sum(normals[i] * normals[(i + 1) % 4], -1), -1, 1))
                for i in range(4))
    sign = np.sign(np.sum(np.cross(b2 - b1, a2 - a1) * r13, -1))
    return omega * sign / (4 * np.pi)


def gauss_linking_number(loop_a, loop_b):
    """Linking number of two closed polygons (n, 3), (m, 3) (last vertex joins the first)."""
    a1, a2 = loop_a, np.roll(loop_a, -1, axis=0)
    b1, b2 = loop_b, np.roll(loop_b, -1, axis=0)
    return float(np.sum(_segment_pair_linking(a1[:, None], a2[:, None], b1[None], b2[None])))


def biot_savart_h(path, wire, far=1e3, margin=5.0):
    """Linking number of the loop "reference, then path backwards" with a closed pedestrian wire.

    path, wire: (T+1, 2) float64 at t_k = k. The wire is closed by vertical legs beyond the time
    range and a return leg `far` metres away, outside the path's slab of time.
    """
    steps = len(path) - 1
    t = np.arange(steps + 1, dtype=np.float64)
    ref = path[0] + (path[-1] - path[0]) * (t / steps)[:, None]
    loop = np.concatenate([np.c_[ref, t], np.c_[path, t][::-1][1:-1]])
    away = np.array([far, 0.0])
    wire3 = np.c_[wire, t]
    closure = np.array([[*wire[-1], steps + margin], [*(wire[-1] + away), steps + margin],
                        [*(wire[0] + away), -margin], [*wire[0], -margin]])
    return gauss_linking_number(loop, np.concatenate([wire3, closure]))


def random_case(rng, steps, n_peds):
    """A smooth random path and linearly moving pedestrians, kept 0.05 m apart at every step."""
    while True:
        start, goal = rng.uniform(-5, 5, 2), rng.uniform(-5, 5, 2)
        s = np.linspace(0, 1, steps + 1)[:, None]
        bumps = sum(rng.normal(0, 2.0, 2) * np.sin((j + 1) * np.pi * s) for j in range(3))
        path = start + (goal - start) * s + bumps
        o0 = rng.uniform(-6, 6, (n_peds, 2))
        vel = rng.normal(0, 0.6, (n_peds, 2))
        wires = o0[:, None] + vel[:, None] * np.arange(steps + 1)[None, :, None]
        if np.min(np.linalg.norm(path[None] - wires, axis=-1)) > 0.05:
            return path, wires


def test_linking_reference_sanity():
    # The reference itself: a Hopf link links once, separated circles do not.
    u = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    circle = np.c_[np.cos(u), np.sin(u), 0 * u]
    linked = np.c_[1 + np.cos(u), 0 * u, np.sin(u)]
    assert abs(gauss_linking_number(circle, linked)) == pytest.approx(1.0, abs=1e-9)
    assert gauss_linking_number(circle, linked + [5.0, 0, 0]) == pytest.approx(0.0, abs=1e-9)


def test_matches_gauss_linking_integral_on_200_random_cases():
    rng = np.random.default_rng(0)
    errors, nonzero = [], 0
    for _ in range(200):
        steps = int(rng.integers(6, 31))
        path, wires = random_case(rng, steps, n_peds=3)
        h = np.asarray(h_jit(jnp.asarray(path, jnp.float32), jnp.asarray(wires, jnp.float32)))
        ref = np.array([biot_savart_h(path, w) for w in wires])
        errors.append(np.max(np.abs(h - ref)))
        nonzero += int(np.any(np.abs(ref) > 0.5))
    assert max(errors) <= 1e-4, f"max error {max(errors)}"
    assert nonzero >= 40, "the random cases should exercise non-zero classes"


def test_worked_sign_example():
    s = np.linspace(0, 1, 21)[:, None]
    ref = np.c_[10 * s, 0 * s]
    below = np.c_[10 * s, -3 * np.sin(np.pi * s)]
    ped = np.broadcast_to([5.0, -1.0], (1, 21, 2))
    np.testing.assert_array_equal(h_signature(ref, ped), [0.0])
    np.testing.assert_array_equal(h_signature(below, ped), [-1.0])
    assert biot_savart_h(below, ped[0]) == pytest.approx(-1.0, abs=1e-9)


def test_batch_shapes_and_broadcasting():
    rng = np.random.default_rng(1)
    paths = rng.normal(size=(5, 13, 2))
    obstacles = rng.normal(size=(5, 4, 13, 2))
    assert h_jit(paths, obstacles).shape == (5, 4)
    assert h_jit(paths, obstacles[0]).shape == (5, 4)  # shared obstacles
    assert h_jit(paths[None], obstacles[None]).shape == (1, 5, 4)
    vm = jax.vmap(h_signature)(jnp.asarray(paths), jnp.asarray(obstacles))
    np.testing.assert_array_equal(vm, h_jit(paths, obstacles))


def test_gradients_are_finite_including_degenerate_cases():
    s = jnp.linspace(0, 1, 21)[:, None]
    path = jnp.concatenate([10 * s, 0 * s], -1)
    head_on = jnp.concatenate([12 - 10 * s, 0 * s], -1)[None]  # meets the path at a sample
    on_start = jnp.broadcast_to(path[0], (1, 21, 2))
    for obstacles in (head_on, on_start, jnp.asarray(np.random.default_rng(2).normal(
            size=(3, 21, 2)), jnp.float32)):
        gp, go = jax.grad(lambda p, o: h_signature(p, o).sum(), argnums=(0, 1))(path, obstacles)
        assert np.all(np.isfinite(gp)) and np.all(np.isfinite(go))


def test_degenerate_head_on_gives_integers():
    s = jnp.linspace(0, 1, 31)[:, None]
    straight = jnp.concatenate([10 * s, 0 * s], -1)
    left = jnp.concatenate([10 * s, 2 * jnp.sin(jnp.pi * s)], -1)
    right = jnp.concatenate([10 * s, -2 * jnp.sin(jnp.pi * s)], -1)
    paths = jnp.stack([straight, left, right])
    peds = []
    for speed in (0.0, 0.3, 1.0, 1.7):  # static and moving head-on, meeting at or between samples
        peds.append(jnp.concatenate([7 - speed * 30 * s, 0 * s], -1))
    h = np.asarray(h_signature(paths, jnp.stack(peds)))
    assert np.all(np.isfinite(h)) and np.all(h == np.round(h))
    # The straight path is the reference; left and right differ from each other.
    np.testing.assert_array_equal(h[0], 0.0)
    assert np.all(h[1] != h[2])


# --- properties (hypothesis) ---------------------------------------------------------------


coords = st.floats(-8, 8, allow_nan=False, width=32)


@st.composite
def scenes(draw):
    steps = 12  # one shape: one compilation
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    path, wires = random_case(rng, steps, n_peds=2)
    return path.astype(np.float32), wires.astype(np.float32)


@settings(max_examples=40, deadline=None)
@given(start=st.tuples(coords, coords), goal=st.tuples(coords, coords),
       seed=st.integers(0, 2**31 - 1))
def test_reference_path_itself_has_h_zero(start, goal, seed):
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, 13)[:, None]
    path = np.asarray(start) + (np.asarray(goal) - np.asarray(start)) * s
    wires = rng.uniform(-10, 10, (3, 1, 2)) + rng.normal(0, 0.5, (3, 1, 2)) * np.arange(13)[:, None]
    np.testing.assert_array_equal(np.asarray(h_jit(path, wires)), 0.0)


@settings(max_examples=30, deadline=None)
@given(scene=scenes(), angle=st.floats(-np.pi, np.pi), shift=st.tuples(coords, coords))
def test_invariant_under_rigid_motions(scene, angle, shift):
    path, wires = scene
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]], np.float32)
    moved = lambda x: x @ rot.T + np.asarray(shift, np.float32)  # noqa: E731
    h = np.asarray(h_jit(path, wires))
    np.testing.assert_array_equal(np.asarray(h_jit(moved(path), moved(wires))), h)
    mirror = np.array([1.0, -1.0], np.float32)  # a reflection reverses orientation
    np.testing.assert_array_equal(np.asarray(h_jit(path * mirror, wires * mirror)), -h)


@settings(max_examples=30, deadline=None)
@given(scene=scenes(), t0=st.floats(-100, 100), refine=st.sampled_from([2, 3]))
def test_invariant_under_time_origin_shift_and_refinement(scene, t0, refine):
    path, wires = scene
    h = np.asarray(h_jit(path, wires))
    # Pedestrians as functions of absolute time t0 + k: same samples, new parametrisation.
    steps = len(path) - 1
    vel = np.diff(wires, axis=1)
    anchor = wires[:, :1] - t0 * vel[:, :1]
    k = np.arange(steps)
    rebuilt = np.concatenate([anchor + (t0 + k[None, :1, None]) * vel[:, :1],
                              wires[:, 1:]], axis=1)
    np.testing.assert_array_equal(np.asarray(h_jit(path, rebuilt)), h)
    # Refining the time grid (linear interpolation, as between samples) keeps the class.
    fine = np.linspace(0, steps, steps * refine + 1)
    interp = lambda x: np.stack([np.interp(fine, np.arange(steps + 1), x[..., d])  # noqa: E731
                                 for d in range(2)], -1)
    fine_wires = np.stack([interp(w) for w in wires])
    np.testing.assert_array_equal(np.asarray(h_jit(interp(path), fine_wires)), h)


# --- class helpers ---------------------------------------------------------------------------


def test_same_class_and_masks():
    a = jnp.array([1.0, 0.0, -1.0])
    b = jnp.array([1.0, 0.0, 1.0])
    assert not bool(same_class(a, b))
    assert bool(same_class(a, b, mask=jnp.array([True, True, False])))
    assert bool(same_class(a, a + 1e-3))  # equality after rounding


def test_first_of_class_marks_one_per_class_among_valid():
    h = jnp.array([[1, 0], [0, 0], [1, 0], [0, 1], [0, 0]], jnp.float32)
    valid = jnp.array([False, True, True, True, True])
    first = np.asarray(first_of_class(h, valid))
    np.testing.assert_array_equal(first, [False, True, True, True, False])
    batched = jax.vmap(first_of_class)(jnp.stack([h, h]), jnp.stack([valid, valid]))
    np.testing.assert_array_equal(batched[1], first)


@pytest.mark.parametrize("k,m", [(1, 0), (7, 5), (40, 6), (33, 13)])
@pytest.mark.parametrize("masked", [False, True])
def test_first_of_class_keys_match_the_pairwise_test(k, m, masked):
    """Packed integer keys give the pairwise same_class answer on 64 random cases a shape: H
    entries in -2..2 with rounding noise, duplicated rows, masked pedestrians (masked entries
    far out of range or NaN, which must not count), M from none to more than two keys."""
    rng = np.random.default_rng(1000 * k + 10 * m + masked)
    h = rng.integers(-2, 3, (64, k, m)).astype(np.float32)
    for b in range(64):
        h[b, rng.random(k) < 0.5] = h[b, rng.integers(0, k)]  # duplicates
    h += rng.uniform(-0.3, 0.3, h.shape).astype(np.float32)
    valid = rng.random((64, k)) < 0.8
    mask = rng.random((64, m)) < 0.7 if masked else np.ones((64, m), bool)
    far = np.where(rng.random(h.shape) < 0.5, np.nan, 40.0).astype(np.float32)
    h = np.where(mask[:, None, :], h, far)
    args = (jnp.asarray(h), jnp.asarray(valid), jnp.asarray(mask))
    got = jax.jit(jax.vmap(first_of_class))(*args)
    want = jax.jit(jax.vmap(first_of_class_pairwise))(*args)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    np.testing.assert_array_equal(  # the pair matrix itself (the connectors' replacement rule)
        np.asarray(jax.jit(jax.vmap(same_class_matrix))(args[0], args[2])),
        np.asarray(jax.jit(jax.vmap(same_class_matrix_pairwise))(args[0], args[2])))
    if not masked:  # without a mask: the same
        np.testing.assert_array_equal(np.asarray(jax.vmap(first_of_class)(*args[:2])),
                                      np.asarray(want))


def test_class_keys_are_equal_iff_same_class_and_flag_what_they_cannot_hold():
    h = jnp.array([[1.0, 0.0, -1.0] * 3, [1.0, 0.0, -1.0] * 3, [1.0, 0.0, 1.0] * 3,
                   [20.0, 0.0, 0.0] * 3])
    keys, exact = class_keys(h)
    assert keys.shape == (4, 2) and keys.dtype == jnp.int32
    assert bool(jnp.all(keys[0] == keys[1])) and not bool(jnp.all(keys[0] == keys[2]))
    np.testing.assert_array_equal(exact, [True, True, True, False])  # 20 is beyond KEY_RANGE
    # a masked-out entry does not count, whatever it holds
    mask = jnp.array([True, True, False] * 3)
    keys, exact = class_keys(h[:3], mask)
    assert bool(jnp.all(keys[0] == keys[2])) and bool(jnp.all(exact))
    # the out-of-range vector matches nothing, not even its copy
    first = first_of_class(jnp.stack([h[3], h[3]]), jnp.array([True, True]))
    np.testing.assert_array_equal(first, [True, True])


# --- classes across replans: relative_h and shift_path -------------------------------------------


def test_relative_h_matches_gauss_linking_with_different_ends():
    """The loop "other forward, path backward" (closed at t = 0 and t = T by straight segments)
    against the independent linking integral, on random pairs with different starts and ends."""
    rng = np.random.default_rng(7)
    steps, checked = 12, 0
    t = np.arange(steps + 1, dtype=np.float64)
    far, margin = 1e3, 5.0
    for _ in range(60):
        path, wires = random_case(rng, steps, n_peds=3)
        other, _ = random_case(rng, steps, n_peds=1)
        if np.min(np.linalg.norm(other[None] - wires, axis=-1)) < 0.05:
            continue
        got = np.asarray(relative_h(path.astype(np.float32), other.astype(np.float32),
                                    wires.astype(np.float32)))
        loop = np.concatenate([np.c_[other, t], np.c_[path, t][::-1]])
        for i, wire in enumerate(wires):
            end, away = steps + margin, [far, 0]
            closure = np.array([[*wire[-1], end], [*(wire[-1] + away), end],
                                [*(wire[0] + away), -margin], [*wire[0], -margin]])
            want = gauss_linking_number(loop, np.concatenate([np.c_[wire, t], closure]))
            if abs(want - round(want)) < 1e-6:  # skip wires through a closing segment
                assert got[i] == round(want)
                checked += 1
    assert checked > 100


@settings(max_examples=30, deadline=None)
@given(scene=scenes(), seed=st.integers(0, 2**31 - 1))
def test_relative_h_generalises_h_ref(scene, seed):
    path, wires = scene
    np.testing.assert_array_equal(relative_h(path, reference_path(path), wires),
                                  h_signature(path, wires))
    np.testing.assert_array_equal(relative_h(path, path, wires), 0.0)
    # Shared ends: the difference of the two H_ref (both against the same straight line).
    rng = np.random.default_rng(seed)
    bump = np.sin(np.pi * np.linspace(0, 1, len(path)))[:, None] * rng.normal(0, 2, 2)
    other = (path + bump).astype(np.float32)
    if np.min(np.linalg.norm(other[None] - wires, axis=-1)) > 0.05:
        np.testing.assert_array_equal(relative_h(path, other, wires),
                                      h_signature(path, wires) - h_signature(other, wires))


def test_shift_path_resamples_and_extrapolates():
    t = jnp.arange(13.0) * 0.2
    line = jnp.stack([1.5 * t, 0.5 - 0.2 * t], -1)
    np.testing.assert_allclose(shift_path(line, 0.05, 0.2), line + jnp.array([0.075, -0.01]),
                               atol=1e-6)
    np.testing.assert_allclose(shift_path(line, 0.0, 0.2), line, atol=1e-6)
    bent = line.at[6:, 1].set(line[6, 1])
    np.testing.assert_allclose(shift_path(bent, 0.1, 0.2)[:5], line[:5] + jnp.array([0.15, -0.02]),
                               atol=1e-6)
