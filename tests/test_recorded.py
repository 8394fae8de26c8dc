"""shine_sim.recorded: resampling recorded tracks to the control period, and reading steps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_sim import recorded
from shine_sim.recorded import FAR, RecordedCrowd


def _straight(n_samples=4, speed=1.0, dt=0.4, y=2.0):
    """One track along +x at `speed` m/s from (0, y), sampled every dt: (1, F, 2), (1, F)."""
    x = speed * dt * np.arange(n_samples)
    xy = np.stack([x, np.full_like(x, y)], -1)[None]
    return xy, np.ones((1, n_samples), bool)


def test_straight_track_every_5cm_at_1_m_per_s():
    xy, present = _straight()
    crowd = recorded.resample(xy, present)  # 0.4 s -> 0.05 s: 8 rows per sample
    assert crowd.n_steps == 24
    k = np.arange(25)
    np.testing.assert_allclose(crowd.positions[0, :, 0], 0.05 * k, atol=1e-6)
    np.testing.assert_allclose(crowd.positions[0, :, 1], 2.0, atol=1e-6)
    assert bool(crowd.present.all())
    # central differences inside, 0 at the track's first and last sample
    np.testing.assert_allclose(crowd.velocities[0, 1:-1], np.tile([1.0, 0.0], (23, 1)),
                               atol=1e-4)
    np.testing.assert_array_equal(crowd.velocities[0, [0, -1]], 0.0)


def test_absent_frames_stay_absent_and_gaps_are_bridged():
    xy = np.array([[[0, 0], [0, 0], [1.0, 0], [1.8, 0]],   # present at samples 2, 3 only
                   [[0, 0], [9, 9], [4.0, 0], [0, 0]]])    # samples 0 and 2; gap at 1
    present = np.array([[False, False, True, True], [True, False, True, False]])
    crowd = recorded.resample(xy, present)
    p = np.asarray(crowd.present)
    np.testing.assert_array_equal(p[0], np.arange(25) >= 16)
    np.testing.assert_array_equal(p[1], np.arange(25) <= 16)
    # absent rows stand far away (slot p at FAR + 10 p), still; never NaN
    np.testing.assert_allclose(crowd.positions[0, :16], np.tile([FAR, FAR], (16, 1)))
    np.testing.assert_allclose(crowd.positions[1, 17:], np.tile([FAR + 10, FAR], (8, 1)))
    np.testing.assert_array_equal(crowd.velocities[0, :16], 0.0)
    # slot 0 from (1, 0) to (1.8, 0) in 0.4 s: 2 m/s, row 20 halfway
    np.testing.assert_allclose(crowd.positions[0, 20], [1.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(crowd.velocities[0, 17:24, 0], 2.0, atol=1e-4)
    # slot 1 bridges its gap (the bogus value at sample 1 is ignored): (0,0) -> (4,0) in 0.8 s
    np.testing.assert_allclose(crowd.positions[1, 4], [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(crowd.positions[1, 8], [2.0, 0.0], atol=1e-6)
    assert np.isfinite(np.asarray(crowd.positions)).all()


def test_start_offset_and_other_rates_keep_the_edge_velocity():
    dt = 0.4 * 10 / 6  # not a whole number of control periods
    xy, present = _straight(n_samples=5, dt=dt)
    crowd = recorded.resample(xy, present, source_dt=dt, start=0.4, n_steps=20)
    np.testing.assert_allclose(crowd.positions[0, :, 0], 0.4 + 0.05 * np.arange(21), atol=1e-5)
    # row 0 is inside the track: its velocity uses the row before the window
    np.testing.assert_allclose(crowd.velocities[0, :, 0], 1.0, atol=1e-3)
    with pytest.raises(ValueError):
        recorded.resample(xy, present, source_dt=0.0)


def test_step_reads_rows_and_holds_the_last_one_beyond_the_end():
    xy, present = _straight()
    crowd = recorded.resample(xy, present)
    pos, vel, here = recorded.step(crowd, 3)
    np.testing.assert_allclose(pos, [[0.15, 2.0]], atol=1e-6)
    np.testing.assert_allclose(vel, [[1.0, 0.0]], atol=1e-4)
    assert here.tolist() == [True]
    pos, vel, here = jax.jit(recorded.step)(crowd, jnp.int32(30))  # T = 24
    np.testing.assert_allclose(pos, [[1.2, 2.0]], atol=1e-6)
    np.testing.assert_array_equal(vel, 0.0)
    assert here.tolist() == [False]
    assert not bool(recorded.step(crowd, -1)[2][0])


def test_step_under_scan_and_vmap_over_crowds():
    a = recorded.resample(*_straight(y=0.0))
    b = recorded.resample(*_straight(speed=2.0, y=1.0))
    both = jax.tree.map(lambda u, v: jnp.stack([u, v]), a, b)
    assert isinstance(both, RecordedCrowd)

    def body(carry, t):
        pos, _, here = jax.vmap(recorded.step, in_axes=(0, None))(both, t)
        return carry, (pos, here)

    _, (pos, here) = jax.lax.scan(body, 0, jnp.arange(26))
    assert pos.shape == (26, 2, 1, 2)
    np.testing.assert_allclose(pos[10, :, 0, 0], [0.5, 1.0], atol=1e-6)
    assert np.asarray(here[:25]).all() and not np.asarray(here[25]).any()


def test_gradients_through_resample_are_finite():
    xy, present = _straight()
    present = present.copy()
    present[0, 0] = False

    def loss(tracks):
        crowd = recorded.resample(tracks, present)
        return jnp.sum(crowd.positions * crowd.present[..., None]) + jnp.sum(crowd.velocities)

    g = jax.grad(loss)(jnp.asarray(xy, jnp.float32))
    assert np.isfinite(np.asarray(g)).all()
    np.testing.assert_array_equal(g[0, 0], 0.0)  # an absent sample does not count
