"""Pedestrian prediction: constant velocity, and a constant-velocity Kalman filter for noisy tracks.

Both produce obstacles for the planner: positions (M, N+1, 2) at t_k = k dt from now (row 0 the
current estimate). Pedestrians are fixed slots with masks; a measurement that is absent, NaN or
inf is ignored (the filter only predicts for that slot), so no NaN reaches the planner.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.numerics import inverse


def constant_velocity(position: jax.Array, velocity: jax.Array, *, steps: int, dt: float
                      ) -> jax.Array:
    """Positions (..., steps+1, 2) from position (..., 2) moving at velocity (..., 2) m/s."""
    t = dt * jnp.arange(steps + 1, dtype=position.dtype)
    return position[..., None, :] + t[:, None] * velocity[..., None, :]


@dataclasses.dataclass(frozen=True)
class KalmanConfig:
    """Constant-velocity Kalman filter. acceleration_std: white-acceleration process noise
    (m/s^2); measurement_std: position noise (m); initial_velocity_std: prior on a new track."""

    acceleration_std: float = 1.0
    measurement_std: float = 0.1
    initial_velocity_std: float = 1.5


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
                config: KalmanConfig = KalmanConfig()) -> tuple[KalmanState, jax.Array]:
    """Advance every slot by dt and fuse the position measurements (M, 2) where present.

    A slot whose measurement is absent or not finite is predicted only; a new measurement on an
    untracked slot starts a track there. Returns (state, used (M,) bool: measurement fused).
    """
    f, q = _transition(dt, config.acceleration_std)
    r = config.measurement_std**2 * jnp.eye(2)
    h = jnp.eye(2, 4)
    usable = present & jnp.all(jnp.isfinite(measurement), -1)
    z = jnp.where(usable[:, None], measurement, 0.0)

    mean = state.mean @ f.T
    cov = f @ state.cov @ f.T + q
    innovation = z - mean[:, :2]
    s = cov[:, :2, :2] + r
    gain = cov[:, :, :2] @ inverse(s)
    updated_mean = mean + jnp.einsum("mij,mj->mi", gain, innovation)
    updated_cov = (jnp.eye(4) - gain @ h) @ cov

    fresh_cov = jnp.diag(jnp.array([config.measurement_std**2] * 2
                                   + [config.initial_velocity_std**2] * 2))
    fresh_mean = jnp.concatenate([z, jnp.zeros_like(z)], -1)
    new = usable & ~state.tracked
    fuse = usable & state.tracked
    mean = jnp.where(new[:, None], fresh_mean, jnp.where(fuse[:, None], updated_mean, mean))
    cov = jnp.where(new[:, None, None], fresh_cov, jnp.where(fuse[:, None, None], updated_cov, cov))
    tracked = state.tracked | usable
    # Untracked slots stay at their neutral values.
    mean = jnp.where(tracked[:, None], mean, 0.0)
    cov = jnp.where(tracked[:, None, None], cov, jnp.eye(4))
    return KalmanState(mean, cov, tracked), usable


def kalman_predict(state: KalmanState, steps: int, dt: float) -> tuple[jax.Array, jax.Array]:
    """Constant-velocity forecast of the filtered tracks: positions (M, steps+1, 2), mask (M,)."""
    positions = constant_velocity(state.mean[:, :2], state.mean[:, 2:], steps=steps, dt=dt)
    return positions, state.tracked
