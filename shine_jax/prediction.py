"""Pedestrian prediction: constant velocity, and a constant-velocity Kalman filter for noisy tracks.

Both produce obstacles for the planner: positions (M, N+1, 2) at t_k = k dt from now (row 0 the
current estimate). Pedestrians are fixed slots with masks; a measurement that is absent, NaN or
inf is ignored (the filter only predicts for that slot), so no NaN reaches the planner. A slot
that a tracker hands to a new person (`new_track`) starts afresh instead of blending two people
into one phantom. `position_uncertainty` gives the radius of the predicted position's confidence
circle along the horizon.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.numerics import inverse, norm


def constant_velocity(position: jax.Array, velocity: jax.Array, *, steps: int, dt: float
                      ) -> jax.Array:
    """Positions (..., steps+1, 2) from position (..., 2) moving at velocity (..., 2) m/s."""
    t = dt * jnp.arange(steps + 1, dtype=position.dtype)
    return position[..., None, :] + t[:, None] * velocity[..., None, :]


@dataclasses.dataclass(frozen=True)
class KalmanConfig:
    """Constant-velocity Kalman filter. acceleration_std: white-acceleration process noise
    (m/s^2); measurement_std: position noise (m); initial_velocity_std: prior on a new track.

    Maneuver gate (off while maneuver_acceleration_std is None): a slot whose measurement is
    unlikely under the filter's own prediction (normalised innovation squared above
    maneuver_gate, the 2-D chi-square quantile: 9.21 is 99 %) is updated as if its process noise
    were maneuver_acceleration_std (m/s^2) for that step instead, so a person who turns or
    stops is followed within a few steps while a steady walker keeps the smooth estimate."""

    acceleration_std: float = 1.0
    measurement_std: float = 0.05  # the tracker model's (shine_sim.perception)
    initial_velocity_std: float = 1.5
    maneuver_acceleration_std: float | None = None
    maneuver_gate: float = 9.21

    def __post_init__(self):
        if self.maneuver_acceleration_std is not None and not (
                self.maneuver_acceleration_std > 0 and self.maneuver_gate > 0):
            raise ValueError("kalman.maneuver_acceleration_std and kalman.maneuver_gate must "
                             "be > 0 (maneuver_acceleration_std None: no gate)")


@struct.dataclass
class KalmanState:
    """Per pedestrian slot: mean (M, 4) [x, y, vx, vy], covariance (M, 4, 4), tracked (M,) bool."""

    mean: jax.Array
    cov: jax.Array
    tracked: jax.Array

    @classmethod
    def empty(cls, n: int) -> KalmanState:
        return cls(jnp.zeros((n, 4)), jnp.tile(jnp.eye(4), (n, 1, 1)), jnp.zeros(n, bool))


def _transition(dt: float, q: float):
    f = jnp.eye(4).at[0, 2].set(dt).at[1, 3].set(dt)
    g = jnp.array([[0.5 * dt**2, 0], [0, 0.5 * dt**2], [dt, 0], [0, dt]])
    return f, q**2 * g @ g.T


def kalman_step(state: KalmanState, measurement: jax.Array, present: jax.Array, *, dt: float,
                config: KalmanConfig = KalmanConfig(), new_track: jax.Array | None = None
                ) -> tuple[KalmanState, jax.Array]:
    """Advance every slot by dt (s) and fuse the position measurements (M, 2) (m) where present.

    A slot whose measurement is absent or not finite is predicted only; a new measurement on an
    untracked slot starts a track there: mean [z, 0], covariance diag(measurement_std^2 x 2,
    initial_velocity_std^2 x 2). new_track (M,) bool, optional: True on the first step a slot
    holds a (new) person; the slot forgets its old track, so a usable measurement starts a fresh
    track and a missing one leaves the slot untracked. None (the default) is the same as all
    False, bit for bit. Returns (state, used (M,) bool: measurement fused or used to start).
    """
    f, q = _transition(dt, config.acceleration_std)
    r = config.measurement_std**2 * jnp.eye(2)
    h = jnp.eye(2, 4)
    usable = present & jnp.all(jnp.isfinite(measurement), -1)
    z = jnp.where(usable[:, None], measurement, 0.0)
    # Slots whose old person is gone count as untracked from here on.
    tracked_before = state.tracked if new_track is None else state.tracked & ~new_track

    fuse_now = usable & tracked_before
    mean = state.mean @ f.T
    propagated = f @ state.cov @ f.T
    cov = propagated + q
    innovation = z - mean[:, :2]
    s = cov[:, :2, :2] + r
    if config.maneuver_acceleration_std is not None:  # a measurement beyond the gate: more noise
        nis = jnp.einsum("mi,mij,mj->m", innovation, inverse(s), innovation)
        _, q_maneuver = _transition(dt, config.maneuver_acceleration_std)
        maneuver = fuse_now & (nis > config.maneuver_gate)  # a measured, tracked slot only
        cov = jnp.where(maneuver[:, None, None], propagated + q_maneuver, cov)
        s = cov[:, :2, :2] + r
    gain = cov[:, :, :2] @ inverse(s)
    updated_mean = mean + jnp.einsum("mij,mj->mi", gain, innovation)
    updated_cov = (jnp.eye(4) - gain @ h) @ cov

    fresh_cov = _fresh_cov(config)
    fresh_mean = jnp.concatenate([z, jnp.zeros_like(z)], -1)
    new = usable & ~tracked_before
    mean = jnp.where(new[:, None], fresh_mean, jnp.where(fuse_now[:, None], updated_mean, mean))
    cov = jnp.where(new[:, None, None], fresh_cov,
                    jnp.where(fuse_now[:, None, None], updated_cov, cov))
    tracked = tracked_before | usable
    # Untracked slots stay at their neutral values.
    mean = jnp.where(tracked[:, None], mean, 0.0)
    cov = jnp.where(tracked[:, None, None], cov, jnp.eye(4))
    return KalmanState(mean, cov, tracked), usable


def _fresh_cov(config: KalmanConfig) -> jax.Array:
    """(4, 4) covariance of a track started from one position measurement."""
    return jnp.diag(jnp.array([config.measurement_std**2] * 2
                              + [config.initial_velocity_std**2] * 2))


def kalman_predict(state: KalmanState, steps: int, dt: float) -> tuple[jax.Array, jax.Array]:
    """Constant-velocity forecast of the filtered tracks: positions (M, steps+1, 2), mask (M,)."""
    positions = constant_velocity(state.mean[:, :2], state.mean[:, 2:], steps=steps, dt=dt)
    return positions, state.tracked


def position_uncertainty(state: KalmanState, steps: int, dt: float,
                         config: KalmanConfig = KalmanConfig(), *, confidence: float = 0.95
                         ) -> jax.Array:
    """Radius (m) of the predicted position's `confidence` circle, (M, steps+1).

    Column k is for t_k = k dt (s) from now (column 0 the filtered estimate, the times of
    `kalman_predict`): the covariance is propagated k steps of dt with the filter's
    constant-velocity model and its white-acceleration process noise (acceleration_std), and the
    radius is sqrt(chi2_2(confidence)) sqrt(lambda_max) with chi2_2(c) = -2 ln(1 - c), the 2-D
    chi-square quantile, and lambda_max the largest eigenvalue of the 2 x 2 position block. The
    circle contains the confidence ellipse, so it holds the position with probability at least
    `confidence` (exactly that when the block is isotropic, as for the filter's own tracks).
    Untracked slots (and any non-finite covariance) give 0.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    scale = math.sqrt(-2.0 * math.log1p(-confidence))
    f, q = _transition(dt, config.acceleration_std)

    def advance(cov, _):
        cov = f @ cov @ f.T + q
        return cov, cov[:, :2, :2]

    cov0 = jnp.where(state.tracked[:, None, None], state.cov, jnp.eye(4))
    _, blocks = jax.lax.scan(advance, cov0, None, length=steps)
    blocks = jnp.concatenate([cov0[None, :, :2, :2], blocks], 0)  # (steps+1, M, 2, 2)
    a, b, c = blocks[..., 0, 0], 0.5 * (blocks[..., 0, 1] + blocks[..., 1, 0]), blocks[..., 1, 1]
    half_gap = norm(jnp.stack([0.5 * (a - c), b], -1))  # finite gradient where isotropic
    largest = 0.5 * (a + c) + half_gap
    positive = largest > 0.0
    radius = (scale * jnp.where(positive, jnp.sqrt(jnp.where(positive, largest, 1.0)), 0.0)).T
    ok = state.tracked[:, None] & jnp.isfinite(radius)
    return jnp.where(ok, radius, 0.0)
