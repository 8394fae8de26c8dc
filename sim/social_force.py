"""Social Force pedestrians in JAX (docs/reference.md, 'Pedestrians: Social Force'), vmappable.

Default model (the corridor benchmark's): Helbing's social force with the elliptical
specification II of the pedestrian interaction (Johansson, Helbing and Shukla 2007), explicit
Euler at 20 Hz. Per pedestrian a (position r_a, velocity v_a, goal g_a, desired speed v0_a):

    dv_a/dt = (v0_a e_a - v_a) / tau                 goal, e_a = (g_a - r_a) / |g_a - r_a|
            + sum_b w_ab f_ab                         other pedestrians and the robot
            + sum_walls (U0 / R) exp(-d_aW / R) n_aW  walls

- f_ab = -grad_d V(b), V = A B exp(-b / B), with d = r_a - r_b and the ellipse semi-minor axis
  b = 0.5 sqrt((|d| + |d - y|)^2 - |y|^2); y = (v_b - v_a) dt_e is the relative displacement over
  the step time dt_e = 0.05 s (spec II; d - y is then the relative position one step ahead). In
  closed form f_ab = A exp(-b / B) (|d| + |d - y|) / (4 b) (d/|d| + (d - y)/|d - y|), whose
  magnitude is about A exp(-b / B); A = 3.0 m/s^2, B = 0.5 m.
- Anisotropy (textbook sign: people ahead weigh more): w = lambda + (1 - lambda)(1 + cos phi) / 2,
  cos phi = e_a . (r_b - r_a) / |r_b - r_a|, lambda = 0.7; e_a is the desired direction.
- The robot is one more source b (its velocity enters y like a pedestrian's); pedestrians do not
  move it.
- Walls: segments (default the corridor, y = +-3.5 for x in [-6.5, 39.5]); d_aW is the distance
  to the closest point of the segment, n_aW the unit vector from it to the pedestrian; the
  exponential wall potential U0 exp(-d / R) of Helbing & Molnar 1995 with U0 = 10 m^2/s^2,
  R = 0.2 m (a pedestrian pushed at the wall by a goal force of 2.8 m/s^2 stays ~0.6 m away).
- Integration (explicit Euler): r += dt v; v = cap(v + dt F) with |v| <= 1.3 v0; a pedestrian
  within `stop_radius` (0.5 m) of its goal stops (v = 0); inside `goal_threshold` (0.2 m) the goal
  force is -v / tau.

Selectable variants, for cross-checks against pysocialforce 1.1.2 (tests/test_social_force.py):
`ped_model="elliptic1"` (Helbing & Molnar 1995, y = |v_b| dt_e e_b, the other's step along its
desired direction; pysocialforce's PedRepulsiveForce with v0 = A B, sigma = B),
`anisotropy="fov"` (weight 1 inside a +-100 deg field of view of the force's source, 0.5
outside), `ped_model="moussaid"` (Moussaid et al. 2009 as pysocialforce's SocialForce has it),
`wall_model="points"` (pysocialforce's ObstacleForce on walls sampled at 10 points/m) and
`integrator="semi_implicit"` (r += dt v_new). `SocialForceConfig.pysocialforce()` is that
simulator's default set (the caller sets desired_speed = 1.3 x initial speed, as it does).

Groups (Moussaid et al. 2010, "The walking behaviour of pedestrian social groups"), with
`group_model` "auto" (the default) or "moussaid" and a `CrowdState.group` id per pedestrian
(-1: alone): members of a group of n >= 2 add the three group forces of pysocialforce 1.1.2's
simulator (its GroupCoherenceForceAlt, GroupRepulsiveForce and GroupGazeForceAlt, the
pedsim_ros forms), with c_a = the group's centre of mass (a included), o_a = the centre of
the others, e_a and g_a the desired direction and the distance to the goal:

    coherence  k_c (tanh(|c_a - r_a| - (n - 1) / 2) + 1) / 2 (c_a - r_a)
    repulsion  k_r sum over members b with |r_a - r_b| <= d_r of (r_a - r_b)
    gaze       k_g (e_a . (o_a - r_a)) / g_a e_a

k_c = `group_coherence` 1.0 s^-2, k_r = `group_repulsion` 1.0 s^-2, d_r =
`group_repulsion_threshold` 0.55 m and k_g = `group_gaze` 1.0 m/s^2 are the values that
pysocialforce's default simulator runs with: d_r and k_r from its [group_repulsive_force]
section; it looks the two Alt forces' factors up in sections (`group_coherence_force_alt`,
`group_gaze_force_alt`) that its default config lacks, so they stay 1.0 (the 3.0 and 4.0 of its
[group_coherence_force] and [group_gaze_force] sections belong to the paper forms, which its
simulator does not run). The coherence pulls a member toward the centre once it is more than
about (n - 1) / 2 m from it; the repulsion pushes members closer than d_r apart, linearly in the
distance; the gaze term projects the others' centre on the walking direction, so a member ahead
of its group (centre behind it) is slowed and one behind is pushed on, by
k_g |o_a - r_a| cos(phi) / g_a. (The paper's gaze, a turn of the head toward a centre outside a
90 degree field of view, is not modelled.) pysocialforce 1.1.2 measures |c_a - r_a| with
`stateutils.speeds`, which reads columns 2:4 of the (n, 2) array and so returns 0: its coherence
is the linear k_c (tanh(-(n - 1) / 2) + 1) / 2 (c_a - r_a), gain 0.269 for a pair, 0.119 for
three, 0.047 for four; `group_coherence_distance=False` (set by `pysocialforce()`) reproduces that.
Singletons, masked pedestrians and pedestrians on their goal (g_a = 0: no gaze) get zero group
force; coincident members give zero, not NaN.

Shapes: P pedestrians (fixed, padded; `mask` marks the present ones). Masked pedestrians exert no
force, feel none and do not move. All norms are safe: coincident positions give finite forces.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from shine_jax.numerics import norm as _norm  # |v|, 0 with a finite gradient at v = 0

CORRIDOR_WALLS = ((-6.5, -3.5, 39.5, -3.5), (-6.5, 3.5, 39.5, 3.5))  # (x0, y0, x1, y1) m


@dataclasses.dataclass(frozen=True)
class SocialForceConfig:
    """Social force parameters (SI units); defaults are the corridor benchmark's."""

    dt: float = 0.05  # s, integration step (20 Hz)
    tau: float = 0.5  # s, relaxation time of the goal force
    ped_model: str = "elliptic2"  # "elliptic2" | "elliptic1" | "moussaid"
    strength: float = 3.0  # A, m/s^2 (elliptic)
    range: float = 0.5  # B, m (elliptic)
    ellipse_dt: float = 0.05  # dt_e, s: step time inside the ellipse
    b_floor: float = 1e-3  # m, lower bound of b in the 1/b factor (finite force when b -> 0)
    anisotropy: str = "cosine"  # "cosine" | "fov" | "none"
    anisotropy_lambda: float = 0.7
    fov_phi_deg: float = 100.0  # half-angle of the field of view ("fov")
    fov_factor: float = 0.5  # weight outside the field of view ("fov")
    moussaid_factor: float = 5.1  # m/s^2 ("moussaid", pysocialforce's social_force.factor)
    moussaid_lambda: float = 2.0
    moussaid_gamma: float = 0.35
    moussaid_n: float = 2.0
    moussaid_n_prime: float = 3.0
    moussaid_wrap_angle: bool = True  # False: pysocialforce's unwrapped angle difference
    walls: tuple[tuple[float, float, float, float], ...] = CORRIDOR_WALLS
    wall_model: str = "exponential"  # "exponential" | "points"
    wall_u0: float = 10.0  # m^2/s^2 ("exponential")
    wall_r: float = 0.2  # m ("exponential")
    wall_factor: float = 10.0  # m/s^2 ("points")
    wall_sigma: float = 0.2  # m ("points")
    wall_threshold: float = 3.0  # m ("points"; plus agent_radius)
    wall_resolution: float = 10.0  # points per m ("points")
    agent_radius: float = 0.35  # m ("points")
    goal_threshold: float = 0.2  # m: inside, the goal force only brakes
    stop_radius: float = 0.5  # m: inside, the pedestrian stops
    max_speed_factor: float = 1.3  # |v| <= factor x desired speed
    integrator: str = "euler"  # "euler" (explicit) | "semi_implicit"
    #: "auto": the group forces wherever the crowd has group ids (CrowdState.group, e.g. the
    #: groups scenario), "moussaid": the same, "none": never.
    group_model: str = "auto"
    group_coherence: float = 1.0  # k_c, 1/s^2 ("moussaid": pysocialforce's effective default)
    group_repulsion: float = 1.0  # k_r, 1/s^2
    group_repulsion_threshold: float = 0.55  # d_r, m
    group_gaze: float = 1.0  # k_g, m/s^2
    group_coherence_distance: bool = True  # False: pysocialforce 1.1.2's tanh at distance 0

    def __post_init__(self):
        for name, options in (("ped_model", ("elliptic2", "elliptic1", "moussaid")),
                              ("group_model", ("auto", "none", "moussaid")),
                              ("anisotropy", ("cosine", "fov", "none")),
                              ("wall_model", ("exponential", "points")),
                              ("integrator", ("euler", "semi_implicit"))):
            if getattr(self, name) not in options:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; expected one of "
                                 f"{options}")

    @classmethod
    def pysocialforce(cls, dt: float = 0.05, **overrides) -> SocialForceConfig:
        """pysocialforce 1.1.2's default simulator (Moussaid social force, point walls)."""
        params = dict(dt=dt, ellipse_dt=dt, ped_model="moussaid", moussaid_wrap_angle=False,
                      anisotropy="none", wall_model="points", max_speed_factor=1.0,
                      integrator="semi_implicit", group_coherence_distance=False)
        params.update(overrides)
        return cls(**params)

    @classmethod
    def calibrated(cls, dt: float = 0.05, **overrides) -> SocialForceConfig:
        """The calibrated crowd preset: CALIBRATED over the defaults (benchmarks.crowd_realism;
        the same values as configs/crowd_calibrated.toml)."""
        return cls(**{"dt": dt, **CALIBRATED, **overrides})


@struct.dataclass
class CrowdState:
    """positions, velocities, goals (P, 2) m, m/s, m; desired_speed (P,) m/s; mask (P,) bool;
    group (P,) int32 group id, -1 walking alone (None: nobody is in a group)."""

    positions: jax.Array
    velocities: jax.Array
    goals: jax.Array
    desired_speed: jax.Array
    mask: jax.Array
    group: jax.Array | None = None


@struct.dataclass
class ForceTerms:
    """Accelerations (P, 2) m/s^2 per term; `total` is their sum (zero for masked pedestrians)."""

    goal: jax.Array
    social: jax.Array
    walls: jax.Array
    group: jax.Array  # zeros unless group_model is not "none" and the crowd has groups

    @property
    def total(self) -> jax.Array:
        return self.goal + self.social + self.walls + self.group


def _unit(v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(v / |v|, |v|), 0 where |v| = 0."""
    n = _norm(v)
    return v / jnp.where(n > 0.0, n, 1.0)[..., None], n


def _angle(u: jax.Array) -> jax.Array:
    """atan2 of unit-or-zero vectors (..., 2); 0 for the zero vector, with a finite gradient."""
    zero = jnp.all(u == 0.0, axis=-1)
    safe = jnp.where(zero[..., None], jnp.array([1.0, 0.0], u.dtype), u)
    return jnp.arctan2(safe[..., 1], safe[..., 0])


def goal_force(state: CrowdState, config: SocialForceConfig) -> jax.Array:
    """(v0 e - v) / tau, or -v / tau within goal_threshold of the goal; (P, 2)."""
    e, dist = _unit(state.goals - state.positions)
    desired = jnp.where((dist > config.goal_threshold)[:, None],
                        state.desired_speed[:, None] * e, 0.0)
    return (desired - state.velocities) / config.tau


def _elliptic_pair(d, y, config):
    """Force on a from b (..., 2) for d = r_a - r_b and ellipse displacement y (..., 2)."""
    d_hat, n1 = _unit(d)
    dy_hat, n2 = _unit(d - y)
    ny = _norm(y)
    q = (n1 + n2) ** 2 - ny**2  # >= 0 by the triangle inequality, up to rounding
    pos = q > 0.0
    b = jnp.where(pos, 0.5 * jnp.sqrt(jnp.where(pos, q, 1.0)), 0.0)
    scale = config.strength * jnp.exp(-b / config.range) * (n1 + n2)
    scale = scale / (4.0 * jnp.maximum(b, config.b_floor))
    return scale[..., None] * (d_hat + dy_hat)


def _moussaid_pair(d, dv, config):
    """pysocialforce's SocialForce pair term for d = r_a - r_b, dv = v_b - v_a; (..., 2)."""
    diff_dir, dist = _unit(d)
    inter = config.moussaid_lambda * dv + diff_dir
    t, t_len = _unit(inter)
    theta = _angle(t) - _angle(diff_dir)
    if config.moussaid_wrap_angle:
        theta = jnp.arctan2(jnp.sin(theta), jnp.cos(theta))
    big_b = jnp.maximum(config.moussaid_gamma * t_len, 1e-9)
    amount_v = jnp.exp(-dist / big_b - (config.moussaid_n_prime * big_b * theta) ** 2)
    amount_a = -jnp.sign(theta) * jnp.exp(-dist / big_b - (config.moussaid_n * big_b * theta) ** 2)
    left = jnp.stack([-t[..., 1], t[..., 0]], axis=-1)
    return config.moussaid_factor * (amount_v[..., None] * t + amount_a[..., None] * left)


def social_force(state: CrowdState, robot_position, robot_velocity, config: SocialForceConfig,
                 robot_mask=True) -> jax.Array:
    """Sum of pedestrian and robot repulsions on each pedestrian; (P, 2) m/s^2.

    robot_position, robot_velocity: (2,) or None (no robot); robot_mask: bool, robot present.
    """
    pos, vel, mask = state.positions, state.velocities, state.mask
    e, _ = _unit(state.goals - pos)
    src_pos, src_vel, src_mask, src_dir = pos, vel, mask, e
    if robot_position is not None:
        rp = jnp.asarray(robot_position, pos.dtype).reshape(1, 2)
        rv = (jnp.zeros_like(rp) if robot_velocity is None
              else jnp.asarray(robot_velocity, pos.dtype).reshape(1, 2))
        src_pos = jnp.concatenate([pos, rp])
        src_vel = jnp.concatenate([vel, rv])
        src_mask = jnp.concatenate([mask, jnp.asarray(robot_mask, bool).reshape(1)])
        src_dir = jnp.concatenate([e, _unit(rv)[0]])
    n_peds, n_src = pos.shape[0], src_pos.shape[0]
    d = pos[:, None, :] - src_pos[None, :, :]  # (P, S, 2), r_a - r_b
    dv = src_vel[None, :, :] - vel[:, None, :]  # v_b - v_a
    if config.ped_model == "elliptic2":
        f = _elliptic_pair(d, config.ellipse_dt * dv, config)
    elif config.ped_model == "elliptic1":
        speed = _norm(src_vel)
        y = config.ellipse_dt * (speed[:, None] * src_dir)[None, :, :]
        f = _elliptic_pair(d, jnp.broadcast_to(y, d.shape), config)
    elif config.ped_model == "moussaid":
        f = _moussaid_pair(d, dv, config)
    else:
        raise ValueError(f"unknown ped_model {config.ped_model!r}")

    if config.anisotropy == "cosine":
        to_src, _ = _unit(-d)
        cos_phi = jnp.sum(e[:, None, :] * to_src, axis=-1)
        lam = config.anisotropy_lambda
        w = lam + (1.0 - lam) * 0.5 * (1.0 + cos_phi)
    elif config.anisotropy == "fov":
        toward = -f  # direction of the force's source, as pysocialforce's FieldOfView
        in_sight = jnp.sum(e[:, None, :] * toward, axis=-1) > _norm(toward) * math.cos(
            math.radians(config.fov_phi_deg))
        w = jnp.where(in_sight, 1.0, config.fov_factor)
    elif config.anisotropy == "none":
        w = jnp.ones(d.shape[:2], pos.dtype)
    else:
        raise ValueError(f"unknown anisotropy {config.anisotropy!r}")

    pair = mask[:, None] & src_mask[None, :]
    pair = pair & ~jnp.eye(n_peds, n_src, dtype=bool)
    return jnp.sum(jnp.where(pair[..., None], w[..., None] * f, 0.0), axis=1)


def _wall_points(config: SocialForceConfig) -> np.ndarray:
    """Points sampled along the walls as pysocialforce does (int(length x resolution) each)."""
    pts = []
    for x0, y0, x1, y1 in config.walls:
        n = int(np.linalg.norm((x0 - x1, y0 - y1)) * config.wall_resolution)
        pts.append(np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=-1))
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def wall_force(state: CrowdState, config: SocialForceConfig) -> jax.Array:
    """Repulsion from the wall segments; (P, 2) m/s^2."""
    pos = state.positions
    if not config.walls:
        return jnp.zeros_like(pos)
    if config.wall_model == "exponential":
        seg = jnp.asarray(config.walls, pos.dtype)  # (W, 4)
        a, b = seg[:, :2], seg[:, 2:]
        ab = b - a
        rel = pos[:, None, :] - a[None]  # (P, W, 2)
        s = jnp.clip(jnp.sum(rel * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
        n, dist = _unit(rel - s[..., None] * ab)
        mag = config.wall_u0 / config.wall_r * jnp.exp(-dist / config.wall_r)
        return jnp.sum(mag[..., None] * n, axis=1)
    if config.wall_model == "points":
        pts = jnp.asarray(_wall_points(config), pos.dtype)  # (K, 2)
        n, dist = _unit(pos[:, None, :] - pts[None])
        dist = dist - config.agent_radius
        near = dist < config.wall_threshold + config.agent_radius
        contrib = jnp.where(near[..., None], n * jnp.exp(-dist / config.wall_sigma)[..., None], 0.)
        return config.wall_factor * jnp.sum(contrib, axis=1)
    raise ValueError(f"unknown wall_model {config.wall_model!r}")


def has_groups(state: CrowdState, config: SocialForceConfig) -> bool:
    """Whether the group forces apply (static): group_model not "none" and state.group set."""
    return config.group_model != "none" and state.group is not None


def group_force(state: CrowdState, config: SocialForceConfig) -> jax.Array:
    """Coherence + repulsion + gaze among group members (module docstring); (P, 2) m/s^2.

    Zero for every pedestrian when config.group_model is "none" or state.group is None, and for
    singletons (group -1 or no other present member with its id) and masked pedestrians.
    Fixed shapes: a (P, P) same-group mask; no gathers by id.
    """
    pos = state.positions
    if not has_groups(state, config):
        return jnp.zeros_like(pos)
    if config.group_model not in ("auto", "moussaid"):
        raise ValueError(f"unknown group_model {config.group_model!r}")
    gid = jnp.asarray(state.group)
    member = state.mask & (gid >= 0)
    same = member[:, None] & member[None, :] & (gid[:, None] == gid[None, :])  # (P, P), a in a
    others = same & ~jnp.eye(pos.shape[0], dtype=bool)
    n_others = jnp.sum(others, axis=1).astype(pos.dtype)
    rel = pos[None, :, :] - pos[:, None, :]  # (P, P, 2), r_b - r_a
    rel_others = jnp.sum(jnp.where(others[..., None], rel, 0.0), axis=1)  # sum_b (r_b - r_a)
    # coherence: toward the centre of mass c_a (a included): c_a - r_a = rel_others / n
    to_centre = rel_others / (n_others + 1.0)[:, None]
    threshold = 0.5 * n_others  # (n - 1) / 2 m
    dist = _norm(to_centre) if config.group_coherence_distance else jnp.zeros_like(threshold)
    soft = 0.5 * (jnp.tanh(dist - threshold) + 1.0)
    coherence = config.group_coherence * soft[:, None] * to_centre
    # repulsion: members within d_r, linear in r_a - r_b
    close = others & (_norm(rel) <= config.group_repulsion_threshold)
    repulsion = -config.group_repulsion * jnp.sum(jnp.where(close[..., None], rel, 0.0), axis=1)
    # gaze: the others' centre o_a projected on the walking direction, over the goal distance
    to_others = rel_others / jnp.maximum(n_others, 1.0)[:, None]  # o_a - r_a
    e, goal_dist = _unit(state.goals - pos)
    away = goal_dist > 0.0
    along = jnp.sum(e * to_others, axis=-1) / jnp.where(away, goal_dist, 1.0)
    gaze = config.group_gaze * jnp.where(away, along, 0.0)[:, None] * e
    in_group = (n_others > 0.0)[:, None]
    return jnp.where(in_group, coherence + repulsion + gaze, 0.0)


def force_terms(state: CrowdState, robot_position=None, robot_velocity=None,
                config: SocialForceConfig = SocialForceConfig(), robot_mask=True) -> ForceTerms:
    """Goal, social (pedestrians + robot), wall and group accelerations; masked rows are zero."""
    m = state.mask[:, None]
    zero = lambda f: jnp.where(m, f, 0.0)
    return ForceTerms(
        goal=zero(goal_force(state, config)),
        social=zero(social_force(state, robot_position, robot_velocity, config, robot_mask)),
        walls=zero(wall_force(state, config)),
        group=zero(group_force(state, config)),
    )


def forces(state: CrowdState, robot_position=None, robot_velocity=None,
           config: SocialForceConfig = SocialForceConfig(), robot_mask=True) -> jax.Array:
    """Total acceleration (P, 2) m/s^2 on every pedestrian (0 for masked ones)."""
    terms = force_terms(state, robot_position, robot_velocity, config, robot_mask)
    if has_groups(state, config):
        return terms.total
    # without groups, the sum the simulator always computed (the compiled program, and so its
    # rounding, stays the one it was before groups existed)
    return terms.goal + terms.social + terms.walls


def step(state: CrowdState, robot_position=None, robot_velocity=None,
         config: SocialForceConfig = SocialForceConfig(), robot_mask=True) -> CrowdState:
    """One integration step of config.dt; masked pedestrians are left unchanged."""
    acc = forces(state, robot_position, robot_velocity, config, robot_mask)
    v_new = state.velocities + config.dt * acc
    v_max = config.max_speed_factor * state.desired_speed
    speed = _norm(v_new)
    v_new = v_new * jnp.where(speed > v_max, v_max / jnp.where(speed > 0, speed, 1.0), 1.0)[:, None]
    arrived = _norm(state.goals - state.positions) < config.stop_radius
    v_new = jnp.where(arrived[:, None], 0.0, v_new)
    if config.integrator == "euler":
        p_new = state.positions + config.dt * state.velocities
    elif config.integrator == "semi_implicit":
        p_new = state.positions + config.dt * v_new
    else:
        raise ValueError(f"unknown integrator {config.integrator!r}")
    m = state.mask[:, None]
    return state.replace(positions=jnp.where(m, p_new, state.positions),
                         velocities=jnp.where(m, v_new, state.velocities))


def rollout(state: CrowdState, robot_positions=None, robot_velocities=None, *,
            config: SocialForceConfig = SocialForceConfig(), n_steps: int | None = None):
    """Scan `step` over time; robot_* (T, 2) or None (then n_steps is required).

    Returns (final state, positions (T+1, P, 2)). Not jitted: wrap it (config, n_steps static).
    """
    if robot_positions is None:
        xs = None
    else:
        rv = jnp.zeros_like(robot_positions) if robot_velocities is None else robot_velocities
        xs = (robot_positions, rv)

    def body(s, x):
        s = step(s, None, None, config) if x is None else step(s, x[0], x[1], config)
        return s, s.positions

    final, traj = jax.lax.scan(body, state, xs, length=n_steps)
    return final, jnp.concatenate([state.positions[None], traj], axis=0)


#: The calibrated crowd's Social Force part (benchmarks/crowd_realism.py --search, 2026-12-24:
#: the best point of max(KS all encounters, KS head-on, KS walking speed) against ETH/UCY); the
#: rest as the default. configs/crowd_calibrated.toml holds the same values for --config, and
#: the preset's desired walking speed too (a scenario field, layout.corridor.speed_mean/std).
CALIBRATED = {"strength": 4.0, "range": 1.25, "anisotropy_lambda": 0.4}
