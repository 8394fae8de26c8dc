"""A mobile robot's people tracker as a perception model: what the planner sees of the crowd.

Assumption (the defaults): a 2-D lidar leg tracker on a Clearpath Jackal, with Gaussian
position noise of 0.05 m per axis and velocity noise of 0.1 m/s per axis, a missed detection
with probability 0.05 per person and step, a 10 m range and a 270 deg field of view centred on
the heading, reporting at most 12 people in fixed slots.

Each step (`observe`):

- a person is visible when present (mask), finite, within `range` of the robot, within
  +-fov_deg / 2 of its heading, and not dropped (an independent Bernoulli(dropout) miss);
- a visible person who already holds a slot keeps it (identity is stable while seen); a holder
  not seen coasts: the slot stays theirs with mask False for up to `coast_steps` consecutive
  missed steps, and is freed on the next miss (and may be given away on that same step);
- free slots go to the visible people who hold none, nearest first (the free slot of lowest
  index gets the nearest), at most as many as there are free slots; such a slot has
  new_track True on that step and a new track id (ids count up from 0 per state);
- reported positions and velocities are the true ones plus Gaussian noise (explicit key).

Shapes: P crowd members (any P >= 0, padded with `mask`), M = n_slots slots. Everything is a
fixed-shape array operation (the assignment is a sort), so `observe` jits and vmaps over scenes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.numerics import norm, wrap_angle


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """The tracker's noise and limits (SI units; defaults: a 2-D lidar leg tracker on a Jackal).

    position_std (m) and velocity_std (m/s): Gaussian noise per axis; dropout: probability of a
    missed detection per person and step; range (m); fov_deg: field of view (deg) centred on the
    heading; n_slots: slots reported (M); coast_steps: missed steps a slot stays with its person.
    """

    position_std: float = 0.05
    velocity_std: float = 0.1
    dropout: float = 0.05
    range: float = 10.0
    fov_deg: float = 270.0
    n_slots: int = 12
    coast_steps: int = 5

    def __post_init__(self):
        if self.position_std < 0 or self.velocity_std < 0:
            raise ValueError("position_std and velocity_std must be >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if self.range <= 0 or not 0.0 < self.fov_deg <= 360.0:
            raise ValueError("range must be positive and fov_deg in (0, 360]")
        if self.n_slots < 1 or self.coast_steps < 0:
            raise ValueError("n_slots must be >= 1 and coast_steps >= 0")


@struct.dataclass
class PerceptionState:
    """The tracker's memory. source (M,) int32: crowd index each slot holds (-1 none);
    track_id (M,) int32 (-1 none); missed (M,) int32: consecutive steps the holder was not seen;
    next_id () int32: the id the next new track gets."""

    source: jax.Array
    track_id: jax.Array
    missed: jax.Array
    next_id: jax.Array


@struct.dataclass
class Tracked:
    """One step's tracks in M slots. positions (M, 2) m and velocities (M, 2) m/s, noisy, zero
    where mask is False; mask (M,) bool: detected this step; new_track (M,) bool: the slot's
    first step with this person; track_id (M,) int32 (-1 empty); source (M,) int32: the crowd
    index the slot holds (-1 empty; a coasting slot keeps its person's index with mask False)."""

    positions: jax.Array
    velocities: jax.Array
    mask: jax.Array
    new_track: jax.Array
    track_id: jax.Array
    source: jax.Array


def init(n_slots: int) -> PerceptionState:
    """The state before the first observation: every slot empty, ids from 0."""
    empty = jnp.full((n_slots,), -1, jnp.int32)
    return PerceptionState(source=empty, track_id=empty, missed=jnp.zeros(n_slots, jnp.int32),
                           next_id=jnp.zeros((), jnp.int32))


def visible(key: jax.Array, *, robot_pose: jax.Array, positions: jax.Array, mask: jax.Array,
            config: PerceptionConfig) -> tuple[jax.Array, jax.Array]:
    """Who the sensor detects this step: (visible (P,) bool, distance (P,) m to the robot).

    robot_pose (3,) [x, y, heading rad]; positions (P, 2) m; mask (P,) bool. Detected: present,
    finite, distance <= range, |bearing - heading| <= fov_deg / 2 and not dropped (Bernoulli
    with probability dropout, from key)."""
    finite = jnp.all(jnp.isfinite(positions), -1)
    offset = jnp.where(finite[:, None], positions, robot_pose[:2]) - robot_pose[:2]
    distance = norm(offset)
    bearing = wrap_angle(jnp.arctan2(offset[:, 1], offset[:, 0]) - robot_pose[2])
    in_view = jnp.abs(bearing) <= 0.5 * math.radians(config.fov_deg)
    if config.fov_deg >= 360.0:
        in_view = jnp.ones_like(in_view)
    detected = jax.random.uniform(key, mask.shape) >= config.dropout
    seen = mask & finite & (distance <= config.range) & in_view & detected
    return seen, distance


def observe(key: jax.Array, state: PerceptionState, *, robot_pose: jax.Array,
            positions: jax.Array, velocities: jax.Array, mask: jax.Array,
            config: PerceptionConfig = PerceptionConfig()) -> tuple[Tracked, PerceptionState]:
    """One tracker step: detect, keep, coast, free and assign slots, add noise (module docstring).

    key: a jax.random key; state: the previous PerceptionState (M = config.n_slots slots);
    robot_pose (3,) [x, y, heading rad]; positions (P, 2) m, velocities (P, 2) m/s and mask (P,)
    bool of the crowd (any P >= 0). Returns (Tracked, the next state).
    """
    m = config.n_slots
    if state.source.shape != (m,):
        raise ValueError(f"state has {state.source.shape[0]} slots, config.n_slots is {m}")
    p = positions.shape[0]
    k_drop, k_pos, k_vel = jax.random.split(key, 3)
    seen, distance = visible(k_drop, robot_pose=robot_pose, positions=positions, mask=mask,
                             config=config)
    # Index p is a sentinel person: never seen, held by empty slots.
    seen_pad = jnp.concatenate([seen, jnp.zeros(1, bool)])
    held = (state.source >= 0) & (state.source < p)
    src = jnp.where(held, state.source, p)

    # Holders: seen ones keep the slot, missed ones coast until coast_steps, then release it.
    holder_seen = held & seen_pad[src]
    missed = jnp.where(holder_seen, 0, jnp.where(held, state.missed + 1, 0))
    keep = held & (missed <= config.coast_steps)
    src = jnp.where(keep, src, p)
    missed = jnp.where(keep, missed, 0)

    # Candidates: seen and holding no kept slot, nearest first.
    taken = jnp.zeros(p + 1, bool).at[src].set(True)[:p]
    candidate = seen & ~taken
    order = jnp.argsort(jnp.where(candidate, distance, jnp.inf), stable=True).astype(jnp.int32)
    order = jnp.concatenate([order, jnp.full(m, p, jnp.int32)])[:m]  # (M,) nearest first
    n_candidates = jnp.sum(candidate)
    free = ~keep
    rank = jnp.cumsum(free) - 1  # r-th free slot gets the r-th nearest candidate
    new = free & (rank < n_candidates)
    src = jnp.where(new, order[jnp.clip(rank, 0, m - 1)], src)
    track_id = jnp.where(new, state.next_id + rank, jnp.where(keep, state.track_id, -1))
    next_id = state.next_id + jnp.sum(new)

    detected = holder_seen | new
    gather = jnp.clip(src, 0, max(p - 1, 0))
    if p:
        true_pos, true_vel = positions[gather], velocities[gather]
    else:
        true_pos = true_vel = jnp.zeros((m, 2), positions.dtype)
    true_vel = jnp.where(jnp.isfinite(true_vel), true_vel, 0.0)
    noisy_pos = true_pos + config.position_std * jax.random.normal(k_pos, (m, 2), true_pos.dtype)
    noisy_vel = true_vel + config.velocity_std * jax.random.normal(k_vel, (m, 2), true_vel.dtype)
    source = jnp.where(src < p, src, -1).astype(jnp.int32)
    tracked = Tracked(positions=jnp.where(detected[:, None], noisy_pos, 0.0),
                      velocities=jnp.where(detected[:, None], noisy_vel, 0.0),
                      mask=detected, new_track=new, track_id=track_id.astype(jnp.int32),
                      source=source)
    next_state = PerceptionState(source=source, track_id=tracked.track_id,
                                 missed=missed.astype(jnp.int32),
                                 next_id=next_id.astype(jnp.int32))
    return tracked, next_state


# -- a planner behind the tracker --------------------------------------------------------------


@struct.dataclass
class PerceivedState:
    """The wrapped planner's state, the tracker's memory and its PRNG key."""

    planner: Any
    tracker: PerceptionState
    key: jax.Array


class Perceived:
    """A planner that sees the crowd through the tracker (shine_sim.planner.PlannerLike).

    init / step take the simulator's exact Observation and hand the planner the tracked one:
    pedestrians in config.n_slots slots with noise, dropouts, range and field of view, and
    pedestrian_new_track set where a slot changed hands. The robot's own pose, velocity and goal
    stay exact (odometry). Other attributes (config, params, the stages) are the planner's.
    """

    def __init__(self, planner, config: PerceptionConfig = PerceptionConfig()):
        self.inner = planner
        self.perception = config

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def see(self, key, tracker, obs):
        """(the observation the planner gets, the tracker's next state) from the exact one."""
        tracked, tracker = observe(key, tracker, robot_pose=obs.robot_pose,
                                   positions=obs.pedestrian_positions,
                                   velocities=obs.pedestrian_velocities,
                                   mask=obs.pedestrian_mask, config=self.perception)
        seen = obs.replace(pedestrian_positions=tracked.positions,
                           pedestrian_velocities=tracked.velocities,
                           pedestrian_mask=tracked.mask, pedestrian_new_track=tracked.new_track)
        return seen, tracker

    def init(self, observation, key=None):
        key = jax.random.PRNGKey(0) if key is None else key
        k_plan, k_see, k_next = jax.random.split(key, 3)
        seen, tracker = self.see(k_see, init(self.perception.n_slots), observation)
        inner = self.inner.init(seen, k_plan)
        return PerceivedState(planner=inner, tracker=tracker, key=k_next)

    def step(self, state: PerceivedState, observation):
        key, k_see = jax.random.split(state.key)
        seen, tracker = self.see(k_see, state.tracker, observation)
        command, inner, info = self.inner.step(state.planner, seen)
        return command, PerceivedState(planner=inner, tracker=tracker, key=key), info
