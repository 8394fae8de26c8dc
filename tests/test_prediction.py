"""Constant-velocity prediction and the Kalman filter on noisy tracks."""

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import prediction as pred

DT = 0.05


def test_constant_velocity_shapes_and_values():
    pos = jnp.array([[1.0, 2.0], [0.0, 0.0]])
    vel = jnp.array([[1.0, 0.0], [0.0, -0.5]])
    out = pred.constant_velocity(pos, vel, steps=30, dt=0.2)
    assert out.shape == (2, 31, 2)
    np.testing.assert_allclose(out[0, -1], [7.0, 2.0], atol=1e-5)
    np.testing.assert_allclose(out[1, 10], [0.0, -1.0], atol=1e-5)


def simulate(seed=0, steps=100, m=3, noise=0.1):
    rng = np.random.default_rng(seed)
    p0, v = rng.uniform(-5, 5, (m, 2)), rng.uniform(-1.5, 1.5, (m, 2))
    t = DT * np.arange(steps)[:, None, None]
    truth = p0 + v * t
    return truth, truth + rng.normal(0, noise, truth.shape), v


def filter_track(measurements, present, dt):
    """The filter over a history of measurements (T, M, 2) with present (T, M); lax.scan."""

    def body(s, xs):
        return pred.kalman_step(s, *xs, dt=dt)[0], None

    return jax.lax.scan(body, pred.KalmanState.empty(measurements.shape[1]),
                        (measurements, present))[0]


filter_jit = jax.jit(filter_track, static_argnames="dt")


def test_kalman_filter_recovers_velocity_from_noisy_tracks():
    truth, noisy, v = simulate()
    present = jnp.ones(noisy.shape[:2], bool)
    state = filter_jit(jnp.asarray(noisy, jnp.float32), present, DT)
    np.testing.assert_allclose(state.mean[:, 2:], v, atol=0.25)
    raw_err = np.abs(noisy[-1] - truth[-1]).mean()
    kf_err = np.abs(np.asarray(state.mean[:, :2]) - truth[-1]).mean()
    assert kf_err < raw_err  # filtering beats the raw measurement
    forecast, mask = pred.kalman_predict(state, 30, 0.2)
    assert forecast.shape == (3, 31, 2) and bool(mask.all())


def test_kalman_ignores_nan_and_absent_measurements_and_starts_new_tracks():
    truth, noisy, _ = simulate(steps=40)
    z = jnp.asarray(noisy, jnp.float32).at[20:25, 0].set(jnp.nan)
    present = jnp.ones(z.shape[:2], bool).at[:30, 2].set(False)  # slot 2 appears at step 30
    state = filter_jit(z, present, DT)
    assert np.all(np.isfinite(state.mean)) and np.all(np.isfinite(state.cov))
    assert bool(state.tracked.all())
    np.testing.assert_allclose(state.mean[:, :2], truth[-1], atol=0.3)
    empty = pred.KalmanState.empty(2)
    s, used = pred.kalman_step(empty, jnp.full((2, 2), jnp.inf), jnp.ones(2, bool), dt=DT)
    assert not bool(used.any()) and not bool(s.tracked.any())
    assert np.all(np.isfinite(s.mean))
