"""Scenarios: robot start, goal and the crowd it meets (docs/reference.md; paper Figs. 3-4).

A `Scenario` is a pytree of fixed shapes (P pedestrian slots with a mask, S goal switches per
pedestrian), so scenarios of one kind and size stack along a leading episode axis and run under
`vmap`. Generators share the signature `(key, n_peds) -> Scenario` (`SCENARIOS`); `episode_keys`
gives the key of episode e of a seed independently of how many episodes are drawn.

- `corridor` (Table II): walls y = +-3.5 (`social_force.CORRIDOR_WALLS`), robot at (0, 0) facing
  +x, success when x > 25 m (goal (30, 0)). Two groups: ceil(n/2) pedestrians start uniformly in
  x in [4, 12], y in [-3, 3] and walk to x = +30 m; floor(n/2) start in x in [20, 35],
  y in [-3, 3] and walk to x = -30 m. "heading +-30 m" is read as the absolute goal x = +-30 m at
  the pedestrian's own start y (straight lanes along the corridor; the first group walks with the
  robot, the second against it). Desired speed ~ N(1.4, 0.26) m/s clipped to [0.5, 2.0];
  pedestrians start walking at their desired speed toward their goal. Starts keep >= 2 m from
  the robot and from each other: pedestrians are placed one after the other, each taking the
  first of 64 uniform candidates that keeps the distance (if none does, the candidate farthest
  from the others; only possible for crowds far denser than the benchmark's).
- `crossflow` (Table III's passing behaviour): open space, robot at (0, 0) facing +x, success when
  x > 20 m (goal (24, 0)). Each pedestrian crosses the robot's straight path y = 0 at x_c ~
  U[3, 17] m, at about the time a 1.4 m/s robot gets there (x_c / 1.4 +- U(1.5) s), heading up to
  25 degrees off the perpendicular; even slots come from the robot's right (y < 0), odd ones from
  its left, and walk on 20 m past the crossing. Desired speed ~ N(1.3, 0.26) m/s clipped to
  [0.5, 2.0]. Starts keep >= 2 m from the robot and each other (first fit of 64 candidates, as in
  the corridor). A crowd that crosses rather than walks along: before/after is well defined for
  nearly every encounter.
- `head_on_switch` (paper Fig. 3): one pedestrian walks head-on toward the robot, 0.3 m to its
  left; at t = 2 s its goal switches from straight ahead to a point 12 m to the robot's right,
  so it sidesteps across the robot's line (at t = 2.9 s, x = 8.3) into the side the robot was
  heading for, and the robot has to change class once.
- `crossing_fast_slow` (paper Fig. 4): a fast (1.8 m/s) and a slow (0.8 m/s) pedestrian cross the
  robot's straight path to its goal, the fast one first from its right, the slow one later from
  its left, both timed to meet the robot near its straight path at its nominal speed.

Goal switches: pedestrian p's goal becomes `switch_goals[p, s]` once the simulated time reaches
`switch_times[p, s]` (s); later slots win. Unused slots hold `NEVER` (a finite, never
reached time). `apply_goal_switches` is what the environment calls every step.

Success: `use_success_x` True -> the robot succeeds when x > success_x, else when its distance
to `goal` is below `goal_radius`. `walls` (static) are the scenario's walls for the crowd model;
`social_force_config` turns them into a `SocialForceConfig`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from shine_sim.social_force import CORRIDOR_WALLS, CrowdState, SocialForceConfig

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

    @property
    def n_slots(self) -> int:
        return self.crowd.mask.shape[-1]

    def social_force_config(self, base: SocialForceConfig = SocialForceConfig()
                            ) -> SocialForceConfig:
        """`base` with this scenario's walls."""
        return dataclasses.replace(base, walls=tuple(self.walls))


def build(robot_start, goal, ped_positions, ped_goals, ped_speeds, *, goal_radius: float = 0.5,
          success_x: float | None = None, walls=(), switch_times=None, switch_goals=None,
          ped_velocities=None) -> Scenario:
    """A Scenario from plain arrays (float32); pedestrians start at their desired velocity.

    ped_positions, ped_goals (P, 2); ped_speeds (P,) desired speeds m/s; success_x None: success
    by distance to goal; switch_times (P, S) s and switch_goals (P, S, 2) (None: S = 1, unused);
    ped_velocities (P, 2) to override the initial velocities.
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
    crowd = CrowdState(positions=pos, velocities=vel, goals=goals, desired_speed=speed,
                       mask=jnp.ones((p,), bool))
    return Scenario(
        robot_start=jnp.asarray(robot_start, f).reshape(3), goal=jnp.asarray(goal, f).reshape(2),
        success_x=jnp.asarray(NEVER if success_x is None else success_x, f),
        goal_radius=jnp.asarray(goal_radius, f),
        use_success_x=jnp.asarray(success_x is not None),
        crowd=crowd, switch_times=jnp.asarray(switch_times, f).reshape(p, -1),
        switch_goals=jnp.asarray(switch_goals, f).reshape(p, -1, 2),
        walls=tuple(tuple(float(c) for c in w) for w in walls))


# -- corridor ----------------------------------------------------------------------------------


def _check_layout(config, ranges: tuple[str, ...]) -> None:
    """One-line ValueErrors for a layout's (lo, hi) ranges, speeds and candidate count."""
    name = type(config).__name__
    for field in ranges:
        value = getattr(config, field)
        if len(value) != 2 or not value[0] <= value[1]:
            raise ValueError(f"{name}.{field} must be (lo, hi) with lo <= hi, got {value}")
    if config.speed_range[0] <= 0 or config.speed_std < 0:
        raise ValueError(f"{name}: speed_range must be positive and speed_std >= 0")
    if config.n_candidates < 1 or config.min_separation < 0:
        raise ValueError(f"{name}: n_candidates must be >= 1 and min_separation >= 0")


@dataclasses.dataclass(frozen=True)
class CorridorConfig:
    """Corridor benchmark layout (m, m/s); defaults: docs/reference.md, 'Corridor benchmark'."""

    forward_x: tuple[float, float] = (4.0, 12.0)  # start x of the group walking to +x
    backward_x: tuple[float, float] = (20.0, 35.0)  # start x of the group walking to -x
    start_y: tuple[float, float] = (-3.0, 3.0)
    forward_goal_x: float = 30.0
    backward_goal_x: float = -30.0
    speed_mean: float = 1.4
    speed_std: float = 0.26
    speed_range: tuple[float, float] = (0.5, 2.0)
    min_separation: float = 2.0  # from the robot and from each other
    n_candidates: int = 64  # start candidates per pedestrian (fixed-iteration rejection)
    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal: tuple[float, float] = (30.0, 0.0)  # beyond the success line: no slowing down at it
    success_x: float = 25.0
    walls: tuple[tuple[float, float, float, float], ...] = CORRIDOR_WALLS

    def __post_init__(self):
        _check_layout(self, ("forward_x", "backward_x", "start_y", "speed_range"))


def _place(key, lo, hi, robot_xy, config: CorridorConfig):
    """Sequential rejection sampling of starts in boxes lo/hi (P, 2); returns (P, 2)."""
    n = lo.shape[0]
    k = config.n_candidates
    keys = jax.random.split(key, n)

    def body(i, pos):
        u = jax.random.uniform(keys[i], (k, 2))
        cand = lo[i] + u * (hi[i] - lo[i])  # (K, 2)
        d_ped = jnp.sqrt(jnp.sum((cand[:, None, :] - pos[None]) ** 2, -1))  # (K, P)
        d_ped = jnp.where(jnp.arange(n)[None, :] < i, d_ped, jnp.inf)
        d_robot = jnp.sqrt(jnp.sum((cand - robot_xy) ** 2, -1))
        d_min = jnp.minimum(jnp.min(d_ped, axis=1), d_robot)
        ok = d_min >= config.min_separation
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(d_min))
        return pos.at[i].set(cand[pick])

    return jax.lax.fori_loop(0, n, body, jnp.zeros((n, 2), jnp.float32))


def corridor(key: jax.Array, n_peds: int = 12, config: CorridorConfig = CorridorConfig()
             ) -> Scenario:
    """The Table II corridor with n_peds pedestrians (static); jit/vmap-able over key."""
    n_fwd = (n_peds + 1) // 2
    forward = np.arange(n_peds) < n_fwd
    lo = np.where(forward[:, None], [config.forward_x[0], config.start_y[0]],
                  [config.backward_x[0], config.start_y[0]]).astype(np.float32)
    hi = np.where(forward[:, None], [config.forward_x[1], config.start_y[1]],
                  [config.backward_x[1], config.start_y[1]]).astype(np.float32)
    k_pos, k_speed = jax.random.split(key)
    robot_xy = jnp.asarray(config.robot_start[:2], jnp.float32)
    pos = _place(k_pos, jnp.asarray(lo), jnp.asarray(hi), robot_xy, config)
    goal_x = jnp.where(jnp.asarray(forward), config.forward_goal_x, config.backward_goal_x)
    goals = jnp.stack([goal_x, pos[:, 1]], -1)
    speed = config.speed_mean + config.speed_std * jax.random.normal(k_speed, (n_peds,))
    speed = jnp.clip(speed, *config.speed_range)
    return build(config.robot_start, config.goal, pos, goals, speed, success_x=config.success_x,
                 walls=config.walls)


# -- crossflow: pedestrians crossing the robot's path ------------------------------------------


@dataclasses.dataclass(frozen=True)
class CrossflowConfig:
    """Crossing-traffic layout (m, m/s, s, rad): pedestrians cross the robot's straight path."""

    cross_x: tuple[float, float] = (3.0, 17.0)  # where a pedestrian crosses y = 0
    robot_speed: float = 1.4  # nominal robot speed that times the crossings
    time_jitter: float = 1.5  # crossing time = cross_x / robot_speed + U(-jitter, jitter)
    max_angle: float = 0.44  # heading off the perpendicular, U(-max, max) (about 25 degrees)
    walk_on: float = 20.0  # goal distance beyond the crossing point
    speed_mean: float = 1.3
    speed_std: float = 0.26
    speed_range: tuple[float, float] = (0.5, 2.0)
    min_separation: float = 2.0  # between starts, and from the robot
    n_candidates: int = 64
    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal: tuple[float, float] = (24.0, 0.0)
    success_x: float = 20.0

    def __post_init__(self):
        _check_layout(self, ("cross_x", "speed_range"))
        if self.robot_speed <= 0 or self.time_jitter < 0:
            raise ValueError(f"crossflow robot_speed must be > 0 and time_jitter >= 0, got "
                             f"{self.robot_speed} and {self.time_jitter}")


def crossflow(key: jax.Array, n_peds: int = 12, config: CrossflowConfig = CrossflowConfig()
              ) -> Scenario:
    """Crossing traffic (Table III's passing behaviour); jit/vmap-able over key. Open space."""
    k_cand, k_speed = jax.random.split(key)
    k = config.n_candidates
    u = jax.random.uniform(k_cand, (n_peds, k, 3))
    speed = jnp.clip(config.speed_mean + config.speed_std * jax.random.normal(k_speed, (n_peds,)),
                     *config.speed_range)
    side = jnp.where(jnp.arange(n_peds) % 2 == 0, 1.0, -1.0)  # +1: from the right (y < 0)
    x_c = config.cross_x[0] + u[..., 0] * (config.cross_x[1] - config.cross_x[0])
    t_c = x_c / config.robot_speed + config.time_jitter * (2.0 * u[..., 1] - 1.0)
    t_c = jnp.maximum(t_c, 0.5)
    angle = config.max_angle * (2.0 * u[..., 2] - 1.0)
    direction = jnp.stack([jnp.sin(angle), side[:, None] * jnp.cos(angle)], -1)  # (P, K, 2)
    crossing = jnp.stack([x_c, jnp.zeros_like(x_c)], -1)
    starts = crossing - direction * (speed[:, None] * t_c)[..., None]
    robot_xy = jnp.asarray(config.robot_start[:2], jnp.float32)

    def body(i, state):
        pos, pick = state
        d_ped = jnp.sqrt(jnp.sum((starts[i][:, None] - pos[None]) ** 2, -1))  # (K, P)
        d_ped = jnp.where(jnp.arange(n_peds)[None, :] < i, d_ped, jnp.inf)
        d_robot = jnp.sqrt(jnp.sum((starts[i] - robot_xy) ** 2, -1))
        d_min = jnp.minimum(jnp.min(d_ped, axis=1), d_robot)
        ok = d_min >= config.min_separation
        j = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(d_min))
        return pos.at[i].set(starts[i, j]), pick.at[i].set(j)

    init = (jnp.zeros((n_peds, 2), jnp.float32), jnp.zeros((n_peds,), jnp.int32))
    pos, pick = jax.lax.fori_loop(0, n_peds, body, init)
    rows = jnp.arange(n_peds)
    goals = crossing[rows, pick] + config.walk_on * direction[rows, pick]
    return build(config.robot_start, config.goal, pos, goals, speed, success_x=config.success_x)


# -- fixed scenarios (paper Figs. 3 and 4) -----------------------------------------------------


def head_on_switch(offset: float = 0.3, switch_time: float = 2.0, speed: float = 1.3,
                   switch_y: float = -12.0) -> Scenario:
    """Fig. 3: one pedestrian head-on, `offset` m to the left, switching sides at switch_time s.

    Robot (0, 0) facing +x, goal (14, 0) (radius 0.5 m). The pedestrian starts at (12, offset)
    walking to (-12, offset); at switch_time its goal becomes (-12, switch_y): with the default
    -12 it sidesteps to the robot's right (about 0.65 m/s sideways) and crosses the robot's line
    y = 0 at t = 2.9 s near x = 8.3 (the Social Force relaxation delays the turn), when the robot
    is near x = 3.5 and already moving right to pass it. (A gentler -4, about 0.25 m/s
    sideways, lets a committed robot keep its side.)
    Open space (no walls).
    """
    return build((0.0, 0.0, 0.0), (14.0, 0.0), [[12.0, offset]], [[-12.0, offset]], [speed],
                 goal_radius=0.5, switch_times=[[switch_time]], switch_goals=[[[-12.0, switch_y]]])


def crossing_fast_slow(fast_speed: float = 1.8, slow_speed: float = 0.8) -> Scenario:
    """Fig. 4: a fast and a slow pedestrian cross the robot's path to (14, 0), open space.

    Fast: from (6, -6) to (6, 20), reaching y = 0 after 3.3 s (when a 1.4 m/s robot is near
    x = 4.5). Slow: from (9, 4.5) to (9, -20), reaching y = 0 after 5.6 s (robot near x = 8).
    """
    return build((0.0, 0.0, 0.0), (14.0, 0.0), [[6.0, -6.0], [9.0, 4.5]],
                 [[6.0, 20.0], [9.0, -20.0]], [fast_speed, slow_speed], goal_radius=0.5)


# -- padding, switches, keys and the registry ---------------------------------------------------


def pad(scenario: Scenario, n_slots: int, n_switches: int | None = None) -> Scenario:
    """Pad the crowd to n_slots pedestrians (masked, standing far away) and the goal switches to
    n_switches slots (unused). Works with leading batch axes. Raises if it would shrink."""
    p, s = scenario.n_slots, scenario.switch_times.shape[-1]
    n_switches = s if n_switches is None else n_switches
    if n_slots < p or n_switches < s:
        raise ValueError(f"cannot pad {p} pedestrians / {s} switches to {n_slots} / {n_switches}")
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
        mask=cat(c.mask, jnp.zeros(lead + (extra,), bool), -1))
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


def _fixed(make):
    def generator(key: jax.Array, n_peds: int | None = None) -> Scenario:
        """Fixed scenario: key and n_peds are ignored (pad with `pad` for more slots)."""
        del key, n_peds
        return make()

    generator.__name__ = make.__name__
    return generator


SCENARIOS = {
    "corridor": corridor,
    "head_on": _fixed(head_on_switch),
    "crossing": _fixed(crossing_fast_slow),
    "crossflow": crossflow,
}


@dataclasses.dataclass(frozen=True)
class LayoutConfig:
    """The generated scenarios' layouts: the config tree's `layout` section (layout.corridor.*,
    layout.crossflow.*); the fixed scenarios have none."""

    corridor: CorridorConfig = CorridorConfig()
    crossflow: CrossflowConfig = CrossflowConfig()


def generator(name: str, layout: LayoutConfig = LayoutConfig()):
    """SCENARIOS[name] as (key, n_peds) -> Scenario with the layout's config (for corridor and
    crossflow)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; use one of {sorted(SCENARIOS)}")
    own = getattr(layout, name, None)
    make = SCENARIOS[name]
    return make if own is None else functools.partial(make, config=own)
