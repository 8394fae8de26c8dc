"""A scenario: the robot's start and goal and the crowd it meets, as one pytree of fixed shapes.

A `Scenario` has P pedestrian slots with a mask and S goal switches per pedestrian, so scenarios
of one kind and size stack along a leading episode axis and run under `vmap`
(shine_sim.scenarios holds the families that generate them). `build` makes one from plain
arrays, `pad` widens its slots, `apply_goal_switches` gives the pedestrians' goals at a time
and `episode_keys` the key of episode e of a seed.

Goal switches: pedestrian p's goal becomes `switch_goals[p, s]` once the simulated time reaches
`switch_times[p, s]` (s); later slots win. Unused slots hold `NEVER` (a finite, never reached
time). Success: `use_success_x` True -> the robot succeeds when x > success_x, else when its
distance to `goal` is below `goal_radius`. `walls` (static) are the scenario's walls for the
crowd model; `social_force_config` turns them into a `SocialForceConfig`. `crowd_model`
(static) names the scenario's own crowd model (shine_sim.env.crowd_model: "social_force",
"orca"). Optional, None unless set: `recorded`, a shine_sim.recorded.RecordedCrowd replayed
instead of a crowd model; `max_steps` () int32, the episode's own deadline in control steps;
`reference_time` () s, `reference_path_length` () m and `reference_nearest` () m (its least centre
distance to anyone else), the replaced human's (replays).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_sim.social_force import CrowdState, SocialForceConfig

NEVER = 1.0e9  # s or m: switch time of unused slots, success_x without a line (finite)
FAR = 1.0e3  # m, where padding pedestrians stand (masked; finite)


@struct.dataclass
class Scenario:
    """One episode's setup; every array may carry leading batch axes.

    robot_start (3,) [x, y, psi] m, rad; goal (2,) m; success_x () m; goal_radius () m;
    use_success_x () bool (True: success when x > success_x, else |p - goal| < goal_radius);
    crowd: CrowdState with P slots at t = 0; switch_times (P, S) s; switch_goals (P, S, 2) m;
    walls (static): wall segments (x0, y0, x1, y1) m of the crowd model. Without a success line
    success_x holds the unreachable NEVER (finite, like every field).
    """

    robot_start: jax.Array
    goal: jax.Array
    success_x: jax.Array
    goal_radius: jax.Array
    use_success_x: jax.Array
    crowd: CrowdState
    switch_times: jax.Array
    switch_goals: jax.Array
    walls: tuple = struct.field(pytree_node=False, default=())
    crowd_model: str = struct.field(pytree_node=False, default="social_force")
    recorded: Any = None
    max_steps: Any = None
    reference_time: Any = None
    reference_path_length: Any = None
    reference_nearest: Any = None

    @property
    def n_slots(self) -> int:
        return self.crowd.mask.shape[-1]

    def social_force_config(self, base: SocialForceConfig = SocialForceConfig()
                            ) -> SocialForceConfig:
        """`base` with this scenario's walls."""
        return dataclasses.replace(base, walls=tuple(self.walls))


def build(robot_start, goal, ped_positions, ped_goals, ped_speeds, *, goal_radius: float = 0.5,
          success_x: float | None = None, walls=(), switch_times=None, switch_goals=None,
          ped_velocities=None, ped_mask=None, ped_groups=None) -> Scenario:
    """A Scenario from plain arrays (float32); pedestrians start at their desired velocity.

    ped_positions, ped_goals (P, 2); ped_speeds (P,) desired speeds m/s; success_x None: success
    by distance to goal; switch_times (P, S) s and switch_goals (P, S, 2) (None: S = 1, unused);
    ped_velocities (P, 2) to override the initial velocities; ped_mask (P,) bool (None: all
    present); ped_groups (P,) int group ids, -1 alone (None: CrowdState.group None, no groups).
    """
    f = jnp.float32
    pos = jnp.asarray(ped_positions, f).reshape(-1, 2)
    goals = jnp.asarray(ped_goals, f).reshape(-1, 2)
    speed = jnp.asarray(ped_speeds, f).reshape(-1)
    if ped_velocities is None:
        d = goals - pos
        n = jnp.sqrt(jnp.sum(d * d, -1, keepdims=True))
        vel = speed[:, None] * d / jnp.maximum(n, 1e-9)
    else:
        vel = jnp.asarray(ped_velocities, f).reshape(-1, 2)
    p = pos.shape[0]
    if switch_times is None:
        switch_times = jnp.full((p, 1), NEVER, f)
        switch_goals = jnp.broadcast_to(goals[:, None, :], (p, 1, 2))
    mask = jnp.ones((p,), bool) if ped_mask is None else jnp.asarray(ped_mask, bool).reshape(p)
    group = None if ped_groups is None else jnp.asarray(ped_groups, jnp.int32).reshape(p)
    crowd = CrowdState(positions=pos, velocities=vel, goals=goals, desired_speed=speed,
                       mask=mask, group=group)
    return Scenario(
        robot_start=jnp.asarray(robot_start, f).reshape(3), goal=jnp.asarray(goal, f).reshape(2),
        success_x=jnp.asarray(NEVER if success_x is None else success_x, f),
        goal_radius=jnp.asarray(goal_radius, f),
        use_success_x=jnp.asarray(success_x is not None),
        crowd=crowd, switch_times=jnp.asarray(switch_times, f).reshape(p, -1),
        switch_goals=jnp.asarray(switch_goals, f).reshape(p, -1, 2),
        walls=tuple(tuple(float(c) for c in w) for w in walls))


def pad(scenario: Scenario, n_slots: int, n_switches: int | None = None) -> Scenario:
    """Pad the crowd to n_slots pedestrians (masked, standing far away) and the goal switches to
    n_switches slots (unused). Works with leading batch axes. Raises if it would shrink."""
    p, s = scenario.n_slots, scenario.switch_times.shape[-1]
    n_switches = s if n_switches is None else n_switches
    if n_slots < p or n_switches < s:
        raise ValueError(f"cannot pad {p} pedestrians / {s} switches to {n_slots} / {n_switches}")
    if scenario.recorded is not None and n_slots > p:
        raise ValueError("cannot pad the crowd of a replay (its recording has fixed slots)")
    c = scenario.crowd
    lead = c.mask.shape[:-1]
    extra = n_slots - p
    far = FAR + 10.0 * np.arange(extra, dtype=np.float32)
    far_xy = jnp.broadcast_to(jnp.asarray(np.stack([far, np.full_like(far, FAR)], -1)),
                              lead + (extra, 2))
    cat = lambda a, b, axis: jnp.concatenate([a, b.astype(a.dtype)], axis=axis)
    crowd = CrowdState(
        positions=cat(c.positions, far_xy, -2), velocities=cat(c.velocities, 0 * far_xy, -2),
        goals=cat(c.goals, far_xy, -2),
        desired_speed=cat(c.desired_speed, jnp.ones(lead + (extra,)), -1),
        mask=cat(c.mask, jnp.zeros(lead + (extra,), bool), -1),
        group=None if c.group is None else cat(c.group, jnp.full(lead + (extra,), -1), -1))
    times = cat(scenario.switch_times, jnp.full(lead + (p, n_switches - s), NEVER), -1)
    goals = cat(scenario.switch_goals, jnp.broadcast_to(c.goals[..., None, :],
                                                        lead + (p, n_switches - s, 2)), -2)
    times = cat(times, jnp.full(lead + (extra, n_switches), NEVER), -2)
    goals = cat(goals, jnp.broadcast_to(far_xy[..., None, :], lead + (extra, n_switches, 2)), -3)
    return scenario.replace(crowd=crowd, switch_times=times, switch_goals=goals)


def apply_goal_switches(scenario: Scenario, goals: jax.Array, time) -> jax.Array:
    """Pedestrian goals (P, 2) at `time` s: the latest due switch of each slot, else `goals`."""
    due = scenario.switch_times <= time + 1e-4  # (P, S); tolerance for float step times
    for s in range(due.shape[-1]):  # static S (small); later slots win
        goals = jnp.where(due[:, s, None], scenario.switch_goals[:, s], goals)
    return goals


def episode_keys(seed: int, n: int) -> jax.Array:
    """Keys (n, 2) of episodes 0..n-1 of `seed`; episode e's key does not depend on n."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda e: jax.random.fold_in(base, e))(jnp.arange(n, dtype=jnp.uint32))
