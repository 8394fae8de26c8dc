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


def speeds_through(measurements, present, new_track, dt=DT):
    """The filter through (T, M, 2) measurements with present (T, M) and new_track None or
    (T, M) bool; returns (final state, (speed (T, M) m/s after each step, tracked (T, M)))."""

    def body(s, xs):
        z, ok, fresh = xs
        s = pred.kalman_step(s, z, ok, dt=dt, new_track=fresh)[0]
        return s, (jnp.linalg.norm(s.mean[:, 2:], axis=-1), s.tracked)

    # A None leaf is an empty pytree for scan: every step gets new_track=None.
    return jax.lax.scan(body, pred.KalmanState.empty(measurements.shape[1]),
                        (measurements, present, new_track))


def slot_switch(noise=0.02, seed=0):
    """One slot: person A from (0, 0) at 1 m/s along x for 2 s (40 steps), then person B
    standing at (3, 2) for 2 s. Measurements (80, 1, 2) with seeded noise; switch step 40."""
    rng = np.random.default_rng(seed)
    t = DT * np.arange(40)
    a = np.stack([t, 0 * t], -1)
    b = np.tile([3.0, 2.0], (40, 1))
    z = np.concatenate([a, b])[:, None] + rng.normal(0, noise, (80, 1, 2))
    return jnp.asarray(z, jnp.float32), jnp.ones((80, 1), bool)


def test_slot_switch_phantom_without_new_track_and_none_with_it():
    z, present = slot_switch()
    _, (speed_old, _) = speeds_through(z, present, None)
    speed_old = np.asarray(speed_old[:, 0])
    assert abs(speed_old[39] - 1.0) < 0.3  # A is tracked
    assert speed_old[40:].max() > 3.0  # the jump of 2.2 m reads as a fast phantom
    flag = jnp.zeros((80, 1), bool).at[40, 0].set(True)
    _, (speed_new, tracked) = speeds_through(z, present, flag)
    speed_new = np.asarray(speed_new[:, 0])
    np.testing.assert_array_equal(speed_new[:40], speed_old[:40])
    assert speed_new[40] == 0.0  # a fresh track starts at rest
    assert speed_new[40:].max() < 0.5
    assert bool(tracked.all())


def test_new_track_none_is_all_false_bit_for_bit_and_restarts_a_tracked_slot():
    truth, noisy, _ = simulate(steps=30)
    z = jnp.asarray(noisy, jnp.float32)
    present = jnp.ones(z.shape[:2], bool).at[10:13, 1].set(False)
    s_none, _ = speeds_through(z, present, None)
    s_false, _ = speeds_through(z, present, jnp.zeros(present.shape, bool))
    for a, b in zip(jax.tree.leaves(s_none), jax.tree.leaves(s_false), strict=True):
        np.testing.assert_array_equal(a, b)
    cfg = pred.KalmanConfig(measurement_std=0.2, initial_velocity_std=2.0)
    m = jnp.array([[1.0, -2.0], [4.0, 5.0], [0.0, 0.0]])
    s, used = pred.kalman_step(s_none, m, jnp.ones(3, bool), dt=DT, config=cfg,
                               new_track=jnp.array([True, False, True]))
    assert used.tolist() == [True, True, True]
    np.testing.assert_array_equal(s.mean[0], [1.0, -2.0, 0.0, 0.0])
    np.testing.assert_allclose(s.cov[0], np.diag([0.04, 0.04, 4.0, 4.0]), rtol=1e-6)
    np.testing.assert_array_equal(s.mean[2], [0.0, 0.0, 0.0, 0.0])
    assert float(np.abs(s.mean[1, :2] - s_none.mean[1, :2]).max()) < 1.0  # slot 1 fused


def test_new_track_without_measurement_untracks_the_slot():
    truth, noisy, _ = simulate(steps=20)
    state, _ = speeds_through(jnp.asarray(noisy, jnp.float32), jnp.ones((20, 3), bool), None)
    z = jnp.array([[jnp.nan, 0.0], [1.0, 1.0], [2.0, 2.0]])
    present = jnp.array([True, False, True])  # slot 0 not finite, slot 1 absent
    s, used = pred.kalman_step(state, z, present, dt=DT, new_track=jnp.array([True, True, False]))
    assert used.tolist() == [False, False, True]
    assert s.tracked.tolist() == [False, False, True]
    np.testing.assert_array_equal(s.mean[:2], np.zeros((2, 4)))
    np.testing.assert_array_equal(s.cov[:2], np.tile(np.eye(4), (2, 1, 1)))
    forecast, mask = pred.kalman_predict(s, 5, 0.2)
    assert mask.tolist() == [False, False, True]
    radius = pred.position_uncertainty(s, 5, 0.2)
    np.testing.assert_array_equal(radius[:2], np.zeros((2, 6)))


def test_position_uncertainty_hand_value_growth_and_fresh_versus_converged():
    cfg = pred.KalmanConfig(measurement_std=0.1)  # acceleration 1 m/s^2, velocity prior 1.5 m/s
    fresh, _ = pred.kalman_step(pred.KalmanState.empty(2), jnp.array([[1.0, 2.0], [0.0, 0.0]]),
                                jnp.array([True, False]), dt=DT, config=cfg)
    radius = np.asarray(pred.position_uncertainty(fresh, 3, 0.2, cfg))
    assert radius.shape == (2, 4) and np.all(np.isfinite(radius))
    k95 = np.sqrt(-2 * np.log(0.05))  # 2.4477
    # t = 0: sigma 0.1; t = 0.2 s: var 0.1^2 + 0.2^2 1.5^2 + 1^2 (0.2^2 / 2)^2 = 0.1004 m^2.
    np.testing.assert_allclose(radius[0, :2], [k95 * 0.1, k95 * np.sqrt(0.1004)], rtol=1e-5)
    np.testing.assert_allclose(radius[0, 1], 0.775587, rtol=1e-5)
    np.testing.assert_array_equal(radius[1], np.zeros(4))
    assert np.all(np.diff(radius[0]) > 0)
    r50 = np.asarray(pred.position_uncertainty(fresh, 3, 0.2, cfg, confidence=0.5))
    np.testing.assert_allclose(r50[0, 0], np.sqrt(2 * np.log(2)) * 0.1, rtol=1e-5)

    _, noisy, _ = simulate(steps=100)
    converged, _ = speeds_through(jnp.asarray(noisy, jnp.float32), jnp.ones((100, 3), bool), None)
    r_conv = np.asarray(pred.position_uncertainty(converged, 10, 0.2, cfg))
    r_fresh = np.asarray(pred.position_uncertainty(fresh, 10, 0.2, cfg))[0]
    assert np.all(np.diff(r_conv, axis=1) > 0)
    assert np.all(r_fresh[1:] > r_conv[:, 1:])  # a fresh track's velocity is barely known


def test_position_uncertainty_is_the_largest_eigenvalue_and_has_finite_gradients():
    cov = jnp.diag(jnp.array([0.09, 0.04, 0.0, 0.0])).at[0, 1].set(0.0)
    state = pred.KalmanState(jnp.zeros((1, 4)), cov[None], jnp.array([True]))
    np.testing.assert_allclose(pred.position_uncertainty(state, 0, 0.2)[0, 0],
                               np.sqrt(-2 * np.log(0.05)) * 0.3, rtol=1e-6)
    fresh, _ = pred.kalman_step(pred.KalmanState.empty(1), jnp.zeros((1, 2)), jnp.array([True]),
                                dt=DT)
    grad = jax.grad(lambda c: pred.position_uncertainty(fresh.replace(cov=c), 4, 0.2).sum())(
        fresh.cov)
    assert np.all(np.isfinite(grad))
    with np.testing.assert_raises(ValueError):
        pred.position_uncertainty(fresh, 4, 0.2, confidence=1.0)


def _turn(config, *, seeds, steps=200, turn_at=100):
    """People walking at 1 m/s along x who turn to y at step turn_at, tracked with 0.05 m noise
    (one walk per seed, vmapped): the filter's velocity error (m/s) per walk and step."""
    rng = np.random.default_rng(seeds)
    v = np.where(np.arange(steps)[:, None] < turn_at, [1.0, 0.0], [0.0, 1.0])
    truth = np.cumsum(v * DT, axis=0)
    z = (truth + rng.normal(0, 0.05, (seeds,) + truth.shape))[:, :, None].astype(np.float32)

    def walk(zs):
        def body(s, zk):
            s = pred.kalman_step(s, zk, jnp.ones(1, bool), dt=DT, config=config)[0]
            return s, s.mean[0, 2:]

        return jax.lax.scan(body, pred.KalmanState.empty(1), zs)[1]

    vel = jax.jit(jax.vmap(walk))(jnp.asarray(z))
    return np.linalg.norm(np.asarray(vel) - v, axis=-1)


def test_maneuver_gate_is_smooth_on_a_straight_walk_and_follows_a_turn():
    """The gated filter (0.25 m/s^2, 2.0 on a maneuver) against the two plain filters over 8
    walks: on the straight part its velocity error stays near the smooth filter's, well below
    the agile one's; in the second after the turn it follows like the agile one, where the
    smooth filter lags."""
    smooth, agile = pred.KalmanConfig(acceleration_std=0.25), pred.KalmanConfig()
    gated = pred.KalmanConfig(acceleration_std=0.25, maneuver_acceleration_std=2.0)
    err = {name: _turn(c, seeds=8).mean(0)
           for name, c in (("smooth", smooth), ("agile", agile), ("gated", gated))}
    steady = {k: e[60:100].mean() for k, e in err.items()}
    after = {k: e[100:120].mean() for k, e in err.items()}
    assert steady["gated"] < 0.6 * steady["agile"] and steady["gated"] < 1.6 * steady["smooth"]
    assert after["gated"] < 0.65 * after["smooth"] and after["gated"] < 1.2 * after["agile"]


def test_maneuver_gate_off_is_the_plain_filter_bit_for_bit_and_bad_values_are_refused():
    truth, noisy, _ = simulate(steps=30)
    z, present = jnp.asarray(noisy, jnp.float32), jnp.ones(noisy.shape[:2], bool)
    plain = filter_jit(z, present, DT)

    def body(s, xs):
        return pred.kalman_step(s, *xs, dt=DT, config=pred.KalmanConfig(
            maneuver_acceleration_std=None, maneuver_gate=1.0))[0], None

    off = jax.jit(lambda z, p: jax.lax.scan(body, pred.KalmanState.empty(3), (z, p))[0])(
        z, present)
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(off), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a slot without a measurement this step is predicted alike, gate or not (its innovation
    # is not a measurement's), and a first measurement starts the same track
    gated = pred.KalmanConfig(maneuver_acceleration_std=2.0)
    present = jnp.array([True, False, True])
    z = jnp.asarray(noisy[-1], jnp.float32) + jnp.array([[0.0, 0.0], [0.0, 0.0], [5.0, 0.0]])
    a = pred.kalman_step(plain, z, present, dt=DT)[0]
    b = pred.kalman_step(plain, z, present, dt=DT, config=gated)[0]
    np.testing.assert_array_equal(np.asarray(a.cov[1]), np.asarray(b.cov[1]))
    np.testing.assert_array_equal(np.asarray(a.mean[1]), np.asarray(b.mean[1]))
    assert float(b.cov[2, 2, 2]) > float(a.cov[2, 2, 2])  # a 5 m jump: the gate opens
    fresh = pred.KalmanState.empty(3)
    for x, y in zip(jax.tree.leaves(pred.kalman_step(fresh, z, present, dt=DT)[0]),
                    jax.tree.leaves(pred.kalman_step(fresh, z, present, dt=DT, config=gated)[0]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for bad in ({"maneuver_acceleration_std": 0.0}, {"maneuver_acceleration_std": 1.0,
                                                       "maneuver_gate": 0.0}):
        try:
            pred.KalmanConfig(**bad)
        except ValueError as e:
            assert "maneuver" in str(e)
        else:
            raise AssertionError(f"KalmanConfig({bad}) was accepted")
