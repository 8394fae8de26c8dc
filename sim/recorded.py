"""A recorded crowd, replayed exactly as recorded (non-reactive) at the closed loop's rate.

A `RecordedCrowd` holds P pedestrian slots sampled every control period (0.05 s) for control
steps 0..T: positions, velocities and presence. `resample` builds one from tracks sampled at the
recording's rate (ETH/UCY: 0.4 s) by linear interpolation between consecutive recorded samples
(a gap inside a track is bridged the same way), rows from any start time on (an episode's
window); steps before a track's first sample or after its last are absent. Velocities are the
central difference of the resampled positions, (x[k+1] - x[k-1]) / (2 dt), where both
neighbours are present, and 0 elsewhere (a track's first and last sample); the neighbours just
outside the window count, so a window cut from inside a track keeps its velocity at its edges.

Absent rows stand far away (slot p at (FAR + 10 p, FAR), the padding convention of
`shine_sim.scenarios.pad`) with velocity 0: finite everywhere, never NaN. `step` reads one
control step; past the last row it holds the last row's positions with nobody present.
Everything is pure JAX: jit-, vmap- and scan-able with the step index traced.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

#: m, where absent pedestrians stand (the value of shine_sim.scenarios.FAR; kept here so that
#: scenarios may import this module without a cycle).
FAR = 1.0e3


@struct.dataclass
class RecordedCrowd:
    """P recorded pedestrians over control steps 0..T (leading batch axes allowed).

    positions (P, T+1, 2) m; velocities (P, T+1, 2) m/s; present (P, T+1) bool. Absent rows:
    positions far away (FAR), velocities 0.
    """

    positions: jax.Array
    velocities: jax.Array
    present: jax.Array

    @property
    def n_slots(self) -> int:
        return self.present.shape[-2]

    @property
    def n_steps(self) -> int:
        """T: the last control step held (rows 0..T)."""
        return self.present.shape[-1] - 1


def far_positions(n_slots: int) -> jax.Array:
    """(P, 2) the standing places of absent slots."""
    far = FAR + 10.0 * jnp.arange(n_slots, dtype=jnp.float32)
    return jnp.stack([far, jnp.full_like(far, FAR)], -1)


def resample(tracks_xy: jax.Array, tracks_present: jax.Array, *, source_dt: float = 0.4,
             control_dt: float = 0.05, start: float = 0.0,
             n_steps: int | None = None) -> RecordedCrowd:
    """Tracks sampled every source_dt resampled to every control_dt.

    tracks_xy (P, F, 2) m, tracks_present (P, F) bool (values of absent samples are ignored);
    sample f at time f source_dt. Row k of the result is time start + k control_dt, for
    k = 0..T with T = n_steps (static; default: the last row at or before the last sample). A
    slot is present at a row when it has a recorded sample at or before that time and one at or
    after it; its position is the linear interpolation between those two samples. Velocities
    use the rows just outside 0..T too, so a window cut from inside a track keeps its velocity
    at its edges. source_dt, control_dt, start and n_steps are static (Python numbers).
    """
    if source_dt <= 0 or control_dt <= 0:
        raise ValueError(f"source_dt and control_dt must be positive, got {source_dt}, "
                         f"{control_dt}")
    xy = jnp.asarray(tracks_xy, jnp.float32)
    present = jnp.asarray(tracks_present, bool)
    n_slots, n_frames = present.shape
    if n_steps is None:
        n_steps = int(np.floor(((n_frames - 1) * source_dt - start) / control_dt + 1e-6))
    if n_steps < 0:
        raise ValueError(f"no control step between start {start} s and the last sample")
    # sample-time coordinate u of rows -1 .. T+1 (host side, static), snapped to whole samples
    u = (start + np.arange(-1, n_steps + 2) * control_dt) / source_dt
    u = np.where(np.abs(u - np.rint(u)) < 1e-6, np.rint(u), u)
    lo, hi = np.floor(u).astype(np.int64), np.ceil(u).astype(np.int64)
    in_time = jnp.asarray((u >= 0) & (u <= n_frames - 1))
    lo_c, hi_c = np.clip(lo, 0, n_frames - 1), np.clip(hi, 0, n_frames - 1)
    frac = jnp.asarray(u - lo, jnp.float32)
    idx = jnp.arange(n_frames)
    prev = jax.lax.cummax(jnp.where(present, idx, -1), axis=1)  # last sample at or before f
    nxt = jax.lax.cummin(jnp.where(present, idx, n_frames), axis=1, reverse=True)
    a, b = prev[:, lo_c], nxt[:, hi_c]  # (P, T+3) the samples around each row
    here = in_time[None] & (a >= 0) & (b < n_frames)
    a_c, b_c = jnp.clip(a, 0, n_frames - 1), jnp.clip(b, 0, n_frames - 1)
    xa = jnp.take_along_axis(xy, a_c[..., None], axis=1)
    xb = jnp.take_along_axis(xy, b_c[..., None], axis=1)
    w = jnp.where(b_c > a_c, ((lo_c[None] - a_c) + frac[None]) / jnp.maximum(b_c - a_c, 1), 0.0)
    pos = xa + w.astype(jnp.float32)[..., None] * (xb - xa)
    pos = jnp.where(here[..., None], pos, far_positions(n_slots)[:, None])
    inner = here[:, 1:-1] & here[:, :-2] & here[:, 2:]
    vel = jnp.where(inner[..., None], (pos[:, 2:] - pos[:, :-2]) / (2.0 * control_dt), 0.0)
    return RecordedCrowd(positions=pos[:, 1:-1], velocities=vel, present=here[:, 1:-1])


def step(recorded: RecordedCrowd, t) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The crowd at control step t (int, may be traced): positions (P, 2) m, velocities (P, 2)
    m/s, present (P,) bool. t > T holds row T with nobody present (velocities 0); t < 0 likewise
    holds row 0. Leading batch axes on `recorded` carry through (t shared)."""
    t = jnp.asarray(t, jnp.int32)
    n_steps = recorded.present.shape[-1] - 1
    i = jnp.clip(t, 0, n_steps)
    inside = (t >= 0) & (t <= n_steps)
    present = jnp.take(recorded.present, i, axis=-1) & inside
    positions = jnp.take(recorded.positions, i, axis=-2)
    velocities = jnp.where(present[..., None], jnp.take(recorded.velocities, i, axis=-2), 0.0)
    return positions, velocities, present
