"""Scenarios: robot start, goal and the crowd it meets (docs/reference.md; paper Figs. 3-4).

A `Scenario` is a pytree of fixed shapes (P pedestrian slots with a mask, S goal switches per
pedestrian), so scenarios of one kind and size stack along a leading episode axis and run under
`vmap`. Generators share the signature `(key, n_peds) -> Scenario` (`SCENARIOS`;
`DEFAULT_N_PEDS` holds each family's default count); `episode_keys` gives the key of episode e
of a seed independently of how many episodes are drawn.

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
- `groups` (social groups, Moussaid et al. 2010): the corridor's walls, robot and success line
  (x > 25 m); n_groups (3) groups of 2-4 members (uniform) walk side by side, neighbours
  0.6-0.8 m apart across the walking direction, the inner members of groups of 3-4 up to
  0.3 m behind the outer ones (abreast to V-shaped); one goal, one speed
  (N(1.2, 0.26) clipped to [0.5, 2.0]) and one group id per group. Even groups come head-on:
  centre x in [12, 30], every member inside y in [-3, 3], goal (-30, centre y). Odd groups
  cross the corridor: from the robot's right or left (equally likely), up to 1.2 rad
  (69 degrees) off the perpendicular toward -x, the outermost member within 0.5 m of the
  band's edge; timed as the crossflow (the centre reaches y = 0 when a 1.4 m/s robot is at
  that x, +- 1.5 s, never before x = 3 m); goal 0.5 m inside the far edge, and 1 m before it
  the goal switches to (-30, that y), so the group walks on along the far wall. Then up to
  n_singles (3) pedestrians alone (group -1), even ones head-on as the groups, odd ones from
  x in [4, 12] with the robot to x = +30, speed N(1.4, 0.26) clipped. Slots: the groups first
  (consecutive), then the singles, then masked padding up to n_peds (12); with fewer slots
  than members the last groups are cut (a group cut to one member walks alone). Each group
  (or single) takes the first of 64 candidate placements that keeps every member >= 1.5 m
  from everyone placed before and >= 2 m from the robot (else the best of them).
- `circle_crossing` (CrowdNav's default, 10 humans by default): open space; each human starts on
  the 4 m circle at a uniform angle, jittered by U(-0.5, 0.5) m per coordinate, drawn again (64
  candidates, fixed shapes) while closer than 0.3 + 0.3 + 0.2 m (the radii and CrowdNav's
  discomfort distance) to a placed human's start or goal or to the robot's start or goal
  (shine_sim.circle_crossing.reset, the DRL training world's placement), and
  walks from rest to its antipode at 1 m/s. The robot starts at (0, -4) facing +y, goal
  (0, 4), success within 0.3 m of it (CrowdNav: the robot's radius).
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

from shine_sim import registry
from shine_sim.scenario import (  # noqa: F401 (the scenario types, re-exported)
    FAR,
    NEVER,
    Scenario,
    apply_goal_switches,
    build,
    episode_keys,
    pad,
)
from shine_sim.social_force import CORRIDOR_WALLS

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


# -- groups: social groups head-on and across the corridor -------------------------------------


@dataclasses.dataclass(frozen=True)
class GroupsConfig:
    """Social groups in the corridor (m, m/s, s, rad); module docstring, 'groups'."""

    n_groups: int = 3
    group_size: tuple[int, int] = (2, 4)  # members per group, uniform in [lo, hi]
    n_singles: int = 3  # pedestrians alone, in the slots the groups leave
    spacing: tuple[float, float] = (0.6, 0.8)  # between neighbours abreast
    v_depth: tuple[float, float] = (0.0, 0.3)  # inner members this far behind the outer ones
    head_on_x: tuple[float, float] = (12.0, 30.0)  # start x of those walking to -x (centre)
    forward_x: tuple[float, float] = (4.0, 12.0)  # start x of the singles walking with the robot
    start_y: tuple[float, float] = (-3.0, 3.0)  # every member starts inside this band
    backward_goal_x: float = -30.0
    forward_goal_x: float = 30.0
    cross_angle: tuple[float, float] = (0.0, 1.2)  # heading off the perpendicular, toward -x
    cross_margin: tuple[float, float] = (0.0, 0.5)  # outermost member inside the band's edge
    cross_x_min: float = 3.0  # no crossing of y = 0 nearer the robot's start
    robot_speed: float = 1.4  # nominal robot speed that times the crossings
    time_jitter: float = 1.5  # s
    far_margin: float = 0.5  # the crossing goal: this far inside the far edge of start_y
    turn_before: float = 1.0  # this far before it, a crossing group turns to backward_goal_x
    group_speed_mean: float = 1.2
    speed_mean: float = 1.4  # singles
    speed_std: float = 0.26
    speed_range: tuple[float, float] = (0.5, 2.0)
    min_separation: float = 1.5  # between pedestrians of different groups (singles included)
    robot_separation: float = 2.0
    n_candidates: int = 64  # placements tried per group or single (fixed-iteration rejection)
    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal: tuple[float, float] = (30.0, 0.0)
    success_x: float = 25.0
    walls: tuple[tuple[float, float, float, float], ...] = CORRIDOR_WALLS

    def __post_init__(self):
        _check_layout(self, ("group_size", "spacing", "v_depth", "head_on_x", "forward_x",
                             "start_y", "cross_angle", "cross_margin", "speed_range"))
        if self.n_groups < 0 or self.n_singles < 0 or self.n_groups + self.n_singles < 1:
            raise ValueError(f"GroupsConfig: n_groups and n_singles must be >= 0 with at least "
                             f"one of them >= 1, got {self.n_groups} and {self.n_singles}")
        if self.group_size[0] < 2 or self.spacing[0] <= 0 or self.v_depth[0] < 0:
            raise ValueError("GroupsConfig: group_size must start at >= 2, spacing > 0 and "
                             "v_depth >= 0")
        if not (0 <= self.cross_angle[0] and self.cross_angle[1] < 1.5):
            raise ValueError(f"GroupsConfig.cross_angle must lie in [0, 1.5) rad, got "
                             f"{self.cross_angle}")
        if self.robot_speed <= 0 or self.time_jitter < 0 or self.robot_separation < 0:
            raise ValueError("GroupsConfig: robot_speed must be > 0, time_jitter and "
                             "robot_separation >= 0")


def _uniform(u, bounds):
    return bounds[0] + u * (bounds[1] - bounds[0])


def _unit_plans(key, size, speed, config: GroupsConfig):
    """Candidate placements (U, K, ...) of every group (first n_groups units) and single.

    size (U,) members per unit (after truncation), speed (U,) m/s. Returns a dict of centre,
    heading, left (U, K, 2), spacing, depth (U, K) m, goal, goal2 (U, K, 2), switch (U, K) s.
    """
    n_units, k = size.shape[0], config.n_candidates
    u = jax.random.uniform(key, (n_units, k, 8), jnp.float32)
    index = jnp.broadcast_to(jnp.arange(n_units)[:, None], (n_units, k))
    is_group = index < config.n_groups
    crossing = is_group & (index % 2 == 1)  # odd groups cross, even ones come head-on
    forward = ~is_group & ((index - config.n_groups) % 2 == 1)  # odd singles walk with it
    n = size.astype(jnp.float32)[:, None]
    v = speed[:, None]
    spacing = _uniform(u[..., 0], config.spacing)
    depth = jnp.where(n >= 3, _uniform(u[..., 1], config.v_depth), 0.0)
    half = 0.5 * (n - 1.0) * spacing  # lateral half-width of the formation
    y_lo, y_hi = config.start_y
    # along the corridor: head-on (groups and even singles) or with the robot (odd singles)
    along_x = jnp.where(forward, _uniform(u[..., 2], config.forward_x),
                        _uniform(u[..., 2], config.head_on_x))
    along_y = y_lo + half + u[..., 3] * jnp.maximum(y_hi - y_lo - 2.0 * half, 0.0)
    along_dir = jnp.where(forward, 1.0, -1.0)
    along_goal_x = jnp.where(forward, config.forward_goal_x, config.backward_goal_x)
    # across it: from the robot's right (sigma = +1, walking +y) or left, alpha toward -x
    alpha = _uniform(u[..., 4], config.cross_angle)
    sigma = jnp.where(u[..., 5] < 0.5, 1.0, -1.0)
    sin_a, cos_a = jnp.sin(alpha), jnp.cos(alpha)
    extent = half * sin_a + depth * cos_a  # how far the formation reaches toward the near edge
    inset = extent + _uniform(u[..., 6], config.cross_margin)
    cross_y = jnp.where(sigma > 0, y_lo + inset, y_hi - inset)
    t_c = jnp.maximum(-sigma * cross_y, 0.0) / (v * cos_a)  # s to reach y = 0
    lag = config.time_jitter * (2.0 * u[..., 7] - 1.0)
    x_c = jnp.maximum(config.robot_speed * (t_c + lag), config.cross_x_min)
    cross_x = x_c + sin_a * v * t_c
    far_y = jnp.where(sigma > 0, y_hi - config.far_margin, y_lo + config.far_margin)
    beyond = jnp.abs(far_y) / cos_a  # m from the crossing point to the crossing goal
    cross_goal = jnp.stack([x_c - sin_a * beyond, far_y], -1)
    turn = (v * t_c + beyond - config.turn_before) / v

    c = crossing[..., None]
    centre = jnp.where(c, jnp.stack([cross_x, cross_y], -1), jnp.stack([along_x, along_y], -1))
    heading = jnp.where(c, jnp.stack([-sin_a, sigma * cos_a], -1),
                        jnp.stack([along_dir, jnp.zeros_like(along_dir)], -1))
    goal = jnp.where(c, cross_goal, jnp.stack([along_goal_x, along_y], -1))
    goal2 = jnp.where(c, jnp.stack([jnp.full_like(far_y, config.backward_goal_x), far_y], -1),
                      goal)
    return {"centre": centre, "heading": heading,
            "left": jnp.stack([-heading[..., 1], heading[..., 0]], -1),
            "spacing": spacing, "depth": depth, "goal": goal, "goal2": goal2,
            "switch": jnp.where(crossing, jnp.maximum(turn, 0.0), NEVER)}


def groups(key: jax.Array, n_peds: int = 12, config: GroupsConfig = GroupsConfig()) -> Scenario:
    """Social groups head-on and across the corridor, plus singles (static n_peds slots);
    jit/vmap-able over key."""
    n_groups, n_units = config.n_groups, config.n_groups + config.n_singles
    k_size, k_plan, k_speed = jax.random.split(key, 3)
    drawn = jax.random.randint(k_size, (n_groups,), config.group_size[0],
                               config.group_size[1] + 1, jnp.int32)
    drawn = jnp.concatenate([drawn, jnp.ones((config.n_singles,), jnp.int32)])
    end = jnp.cumsum(drawn)
    start = end - drawn
    size = jnp.clip(jnp.minimum(drawn, n_peds - start), 1, None)  # the last ones may not fit
    slot = jnp.arange(n_peds)
    unit = jnp.sum(slot[:, None] >= end[None, :], axis=1)  # (P,); n_units: padding
    present = unit < n_units
    unit = jnp.minimum(unit, n_units - 1)
    is_group = unit < n_groups
    mean = jnp.where(jnp.arange(n_units) < n_groups, config.group_speed_mean, config.speed_mean)
    speed = jnp.clip(mean + config.speed_std * jax.random.normal(k_speed, (n_units,),
                                                                 jnp.float32),
                     *config.speed_range).astype(jnp.float32)
    plans = _unit_plans(k_plan, size, speed, config)

    # every slot's start under every candidate of its unit: (K, P, 2)
    member = (slot - start[unit]).astype(jnp.float32)
    n = size[unit].astype(jnp.float32)
    inner = (member > 0) & (member < n - 1)
    lateral = (member - 0.5 * (n - 1.0))[:, None] * plans["spacing"][unit]  # (P, K)
    back = jnp.where(inner[:, None], plans["depth"][unit], 0.0)
    cand = (plans["centre"][unit] + lateral[..., None] * plans["left"][unit]
            - back[..., None] * plans["heading"][unit])
    cand = jnp.swapaxes(cand, 0, 1)  # (K, P, 2)
    robot_xy = jnp.asarray(config.robot_start[:2], jnp.float32)

    def body(u, state):
        pos, placed, pick = state
        mine = present & (unit == u)
        d = jnp.sqrt(jnp.sum((cand[:, :, None] - pos[None, None]) ** 2, -1))  # (K, P, P)
        d = jnp.where(mine[None, :, None] & placed[None, None, :], d, jnp.inf)
        gap = jnp.min(d, axis=(1, 2)) - config.min_separation
        d_robot = jnp.sqrt(jnp.sum((cand - robot_xy) ** 2, -1))
        gap_robot = jnp.min(jnp.where(mine[None], d_robot, jnp.inf), 1) - config.robot_separation
        margin = jnp.minimum(gap, gap_robot)
        ok = margin >= 0.0
        j = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(margin))
        return (jnp.where(mine[:, None], cand[j], pos), placed | mine,
                pick.at[u].set(j.astype(jnp.int32)))

    init = (jnp.zeros((n_peds, 2), jnp.float32), jnp.zeros((n_peds,), bool),
            jnp.zeros((n_units,), jnp.int32))
    pos, _, pick = jax.lax.fori_loop(0, n_units, body, init)
    j = pick[unit]
    goals, goal2 = plans["goal"][unit, j], plans["goal2"][unit, j]
    switch = plans["switch"][unit, j]
    far = FAR + 10.0 * slot.astype(jnp.float32)
    far_xy = jnp.stack([far, jnp.full_like(far, FAR)], -1)
    keep = present[:, None]
    pos, goals = jnp.where(keep, pos, far_xy), jnp.where(keep, goals, far_xy)
    goal2 = jnp.where(keep, goal2, far_xy)
    gid = jnp.where(present & is_group & (n >= 2), unit, -1)
    return build(config.robot_start, config.goal, pos, goals,
                 jnp.where(present, speed[unit], 1.0), success_x=config.success_x,
                 walls=config.walls, switch_times=jnp.where(present, switch, NEVER)[:, None],
                 switch_goals=goal2[:, None], ped_mask=present, ped_groups=gid)


# -- circle crossing: CrowdNav's default scenario ----------------------------------------------


@dataclasses.dataclass(frozen=True)
class CircleCrossingLayout:
    """CrowdNav's circle crossing (m, m/s); module docstring, 'circle_crossing'."""

    circle_radius: float = 4.0
    placement_noise: float = 0.5  # per coordinate, uniform
    human_radius: float = 0.3
    robot_radius: float = 0.3
    #: beyond the sum of radii: CrowdNav's generator rejects a start within the two radii plus
    #: its discomfort distance (0.2 m) of anyone's start or goal, the robot's included
    placement_margin: float = 0.2
    human_speed: float = 1.0
    start_at_rest: bool = True  # as CrowdNav's humans; False: at their desired velocity
    n_candidates: int = 64  # start candidates per human (fixed-iteration rejection)
    goal_radius: float = 0.3  # success: the robot within this of its goal (CrowdNav: its radius)

    def __post_init__(self):
        for name in ("circle_radius", "human_radius", "robot_radius", "human_speed",
                     "goal_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CircleCrossingLayout.{name} must be > 0, got "
                                 f"{getattr(self, name)}")
        if self.placement_noise < 0 or self.placement_margin < 0 or self.n_candidates < 1:
            raise ValueError("CircleCrossingLayout: placement_noise and placement_margin must "
                             "be >= 0 and n_candidates >= 1")


def circle_crossing(key: jax.Array, n_peds: int = 10,
                    config: CircleCrossingLayout = CircleCrossingLayout()) -> Scenario:
    """CrowdNav's circle crossing with n_peds humans (static); jit/vmap-able over key. The
    placement is the DRL training world's (shine_sim.circle_crossing.reset)."""
    from shine_sim import circle_crossing as training_world

    world = training_world.CircleCrossingConfig(
        circle_radius=config.circle_radius, n_humans=n_peds, human_radius=config.human_radius,
        human_speed=config.human_speed, robot_radius=config.robot_radius,
        placement_noise=config.placement_noise, placement_margin=config.placement_margin,
        n_candidates=config.n_candidates)
    crowd = training_world.reset(key, world).crowd
    r = config.circle_radius
    scenario = build((0.0, -r, 0.5 * np.pi), (0.0, r), crowd.positions, crowd.goals,
                     crowd.desired_speed, goal_radius=config.goal_radius,
                     ped_velocities=jnp.zeros_like(crowd.positions) if config.start_at_rest
                     else None)
    return dataclasses.replace(scenario, crowd_model="orca")  # CrowdNav's humans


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


def _fixed(make):
    def generator(key: jax.Array, n_peds: int | None = None) -> Scenario:
        """Fixed scenario: key and n_peds are ignored (pad with `pad` for more slots)."""
        del key, n_peds
        return make()

    generator.__name__ = make.__name__
    return generator


#: name -> (key, n_peds) -> Scenario for every family that is not built from recordings (the
#: names and their functions: shine_sim.registry.SCENARIOS).
SCENARIOS = {}
for _name, _fam in registry.SCENARIOS.items():
    if _fam.source != "recordings":
        _make = globals()[_fam.make or _name]
        SCENARIOS[_name] = _fixed(_make) if _fam.source == "fixed" else _make

#: Each family's default pedestrian count (its generator's n_peds default); None: fixed
#: pedestrians (n_peds is ignored).
DEFAULT_N_PEDS = {name: fam.n_peds for name, fam in registry.SCENARIOS.items()
                  if name in SCENARIOS}


@dataclasses.dataclass(frozen=True)
class LayoutConfig:
    """The generated scenarios' layouts: the config tree's `layout` section (layout.corridor.*,
    layout.crossflow.*, layout.groups.*, layout.circle_crossing.*); the fixed scenarios have
    none."""

    corridor: CorridorConfig = CorridorConfig()
    crossflow: CrossflowConfig = CrossflowConfig()
    groups: GroupsConfig = GroupsConfig()
    circle_crossing: CircleCrossingLayout = CircleCrossingLayout()


def generator(name: str, layout: LayoutConfig = LayoutConfig()):
    """SCENARIOS[name] as (key, n_peds) -> Scenario with the layout's config (for the
    generated families: corridor, crossflow, groups, circle_crossing)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; use one of {sorted(SCENARIOS)}")
    own = getattr(layout, name, None)
    make = SCENARIOS[name]
    return make if own is None else functools.partial(make, config=own)
