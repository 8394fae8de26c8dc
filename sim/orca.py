"""ORCA pedestrians in JAX (CrowdNav's human policy), with social_force.step's call signature.

Optimal Reciprocal Collision Avoidance (van den Berg, Guy, Lin and Manocha 2011, "Reciprocal
n-body collision avoidance"), as RVO2 computes one agent's new velocity and as CrowdNav (the DRL
crowd-navigation benchmark) configures it for its humans:

- Preferred velocity: toward the goal at the human's v_pref (`CrowdState.desired_speed`),
  v_pref d / max(|d|, goal_stop_radius) with d = goal - position, so that it slows down linearly
  inside goal_stop_radius and stops at the goal (CrowdNav: d / max(|d|, 1 m) at v_pref = 1 m/s).
- Neighbours: the max_neighbours (10) nearest present agents closer than neighbour_distance
  (10 m), nearest first. The robot is one more agent (radius robot_radius, its velocity) only
  with config.robot_visible and robot_mask; CrowdNav's robot is invisible (`visible: false`).
- One half-plane per neighbour b. With combined radius R (ORCA radius radius + radius_margin
  per agent, 0.31 m for CrowdNav's humans), relative position x = p_b - p_a, relative velocity
  y = v_a - v_b: the velocity obstacle truncated at time_horizon tau (5 s) is the cone from the
  origin tangent to the disc (x, R), cut off by the disc (x / tau, R / tau). u is the vector from
  y to the closest point of its boundary and n the outward normal there; the permitted
  velocities are {v : (v - (v_a + u / 2)) . n >= 0} (each agent takes half the responsibility).
  Overlapping agents (|x| <= R) use the disc (x / dt, R / dt) of one step instead; for
  coincident agents at equal velocities (no direction at all) the lower index is pushed along +x
  and the higher along -x, so the two separate.
- New velocity: the point closest to the preferred velocity inside every half-plane and the disc
  |v| <= max_speed_factor v_pref, solved as RVO2 does (a 2-D program over the half-planes taken
  in order, re-solved on the violated line: one-dimensional programs on each line); when that
  region is empty, the velocity in the disc that minimises the largest penetration
  max_b (v_a + u_b / 2 - v) . n_b (RVO2's third program, a 3-D program solved the same way).
- Then position += dt v_new and velocity = v_new.

CrowdNav's humans decide every 0.25 s (its time step); ours re-solve on every call, one per
0.05 s control period of sim/env.py (dt, also the step of the overlap case).

Shapes: P pedestrians (fixed, padded; `mask` marks the present ones); masked pedestrians are
left unchanged and are nobody's neighbour. The per-agent programs are vmapped over agents and
run as fixed-length scans over the K = min(max_neighbours, sources) half-planes; the infeasible
branch costs O(K^3) per agent and is computed for every agent (a select, as under vmap). All
divisions are guarded: coincident agents and P = 0 give finite velocities.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from shine_jax.numerics import norm as _norm
from shine_sim.social_force import CrowdState


@dataclasses.dataclass(frozen=True)
class ORCAConfig:
    """ORCA crowd parameters (SI units); defaults are CrowdNav's humans at our 20 Hz step."""

    dt: float = 0.05  # s, step (one control period; CrowdNav: 0.25 s)
    radius: float = 0.3  # m, a human's body radius
    radius_margin: float = 0.01  # m, ORCA radius = radius + margin (CrowdNav's + 0.01)
    neighbour_distance: float = 10.0  # m, neighbours strictly closer than this
    max_neighbours: int = 10
    time_horizon: float = 5.0  # s, tau
    robot_radius: float = 0.325  # m, the simulator's robot body (ORCA radius + radius_margin)
    robot_visible: bool = False  # CrowdNav's robot `visible: false`
    max_speed_factor: float = 1.0  # |v| <= factor x desired_speed (v_pref)
    goal_stop_radius: float = 1.0  # m, preferred speed v_pref |d| / radius inside it
    epsilon: float = 1e-5  # RVO2's RVO_EPSILON: |det| below it means parallel lines

    def __post_init__(self):
        for name in ("dt", "time_horizon", "goal_stop_radius", "neighbour_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.max_neighbours < 0:
            raise ValueError(f"max_neighbours must be >= 0, got {self.max_neighbours}")
        if self.radius < 0 or self.robot_radius < 0 or self.max_speed_factor < 0:
            raise ValueError("radius, robot_radius and max_speed_factor must be >= 0")

    @property
    def orca_radius(self) -> float:
        """A human's radius inside ORCA, m."""
        return self.radius + self.radius_margin


# ----------------------------------------------------------------------------- geometry


def _det(a: jax.Array, b: jax.Array) -> jax.Array:
    """2-D cross product a_x b_y - a_y b_x over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


def _safe_unit(v: jax.Array, fallback: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(v / |v|, |v|); `fallback` (broadcastable to v) where |v| = 0."""
    n = _norm(v)
    unit = v / jnp.where(n > 0.0, n, 1.0)[..., None]
    return jnp.where((n > 0.0)[..., None], unit, fallback), n


def preferred_velocities(state: CrowdState, config: ORCAConfig = ORCAConfig()) -> jax.Array:
    """v_pref d / max(|d|, goal_stop_radius), d = goal - position; (P, 2) m/s."""
    d = state.goals - state.positions
    scale = state.desired_speed / jnp.maximum(_norm(d), config.goal_stop_radius)
    return d * scale[:, None]


def half_planes(rel_pos: jax.Array, rel_vel: jax.Array, *, velocity: jax.Array,
                combined_radius: jax.Array, tie: jax.Array, time_horizon: float,
                dt: float) -> tuple[jax.Array, jax.Array]:
    """ORCA half-planes of agent a against neighbours b (any leading shape ...).

    rel_pos = p_b - p_a (..., 2) m, rel_vel = v_a - v_b (..., 2) m/s, velocity = v_a (..., 2),
    combined_radius (...) m, tie (...) +-1: the x direction a is pushed along when a and b are
    coincident with equal velocities. Returns (point, direction), each (..., 2): the permitted
    velocities lie left of the directed line, det(direction, point - v) <= 0.
    """
    r = combined_radius
    r_sq = r * r
    dist_sq = _dot(rel_pos, rel_pos)
    fallback = jnp.stack([tie, jnp.zeros_like(tie)], -1)

    # Not overlapping: the cut-off disc (x / tau, R / tau) or a leg of the cone.
    w = rel_vel - rel_pos / time_horizon
    w_len_sq = _dot(w, w)
    dot1 = _dot(w, rel_pos)
    on_cutoff = (dot1 < 0.0) & (dot1 * dot1 > r_sq * w_len_sq)
    unit_w, w_len = _safe_unit(w, fallback)
    dir_cut = jnp.stack([unit_w[..., 1], -unit_w[..., 0]], -1)
    u_cut = (r / time_horizon - w_len)[..., None] * unit_w

    safe_dist_sq = jnp.where(dist_sq > 0.0, dist_sq, 1.0)[..., None]
    leg = jnp.sqrt(jnp.maximum(dist_sq - r_sq, 0.0))
    px, py = rel_pos[..., 0], rel_pos[..., 1]
    dir_left = jnp.stack([px * leg - py * r, px * r + py * leg], -1) / safe_dist_sq
    dir_right = -jnp.stack([px * leg + py * r, -px * r + py * leg], -1) / safe_dist_sq
    dir_leg = jnp.where((_det(rel_pos, w) > 0.0)[..., None], dir_left, dir_right)
    u_leg = _dot(rel_vel, dir_leg)[..., None] * dir_leg - rel_vel

    # Overlapping: the disc (x / dt, R / dt) of one step.
    w_col = rel_vel - rel_pos / dt
    unit_col, col_len = _safe_unit(w_col, fallback)
    dir_col = jnp.stack([unit_col[..., 1], -unit_col[..., 0]], -1)
    u_col = (r / dt - col_len)[..., None] * unit_col

    overlap = (dist_sq <= r_sq)[..., None]
    cut = on_cutoff[..., None]
    direction = jnp.where(overlap, dir_col, jnp.where(cut, dir_cut, dir_leg))
    u = jnp.where(overlap, u_col, jnp.where(cut, u_cut, u_leg))
    return velocity + 0.5 * u, direction


# ----------------------------------------------------------------------------- programs


def _line_programs(points, directions, valid, opt, radius, direction_opt: bool, eps):
    """RVO2's one-dimensional program on every line i against the valid lines j < i and the
    disc |v| <= radius, for all i at once (it does not depend on the running solution).

    points, directions (K, 2); valid (K,); opt (2,). Returns (solution (K, 2), ok (K,)).
    direction_opt: maximise v . opt along the line; else the point nearest opt.
    """
    k = points.shape[0]
    dot = _dot(points, directions)
    disc = dot * dot + radius * radius - _dot(points, points)
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t_left, t_right = -dot - sq, -dot + sq
    denom = _det(directions[:, None, :], directions[None, :, :])  # (i, j)
    numer = _det(directions[None, :, :], points[:, None, :] - points[None, :, :])
    earlier = jnp.arange(k)[None, :] < jnp.arange(k)[:, None]
    active = valid[None, :] & earlier
    parallel = jnp.abs(denom) <= eps
    t = numer / jnp.where(parallel, 1.0, denom)
    bound_right = active & ~parallel & (denom >= 0.0)
    bound_left = active & ~parallel & (denom < 0.0)
    t_right = jnp.minimum(t_right, jnp.min(jnp.where(bound_right, t, jnp.inf), axis=1))
    t_left = jnp.maximum(t_left, jnp.max(jnp.where(bound_left, t, -jnp.inf), axis=1))
    ok = (disc >= 0.0) & ~jnp.any(active & parallel & (numer < 0.0), axis=1) & (t_left <= t_right)
    if direction_opt:
        t_best = jnp.where(_dot(directions, opt[None, :]) > 0.0, t_right, t_left)
    else:
        t_best = jnp.clip(_dot(directions, opt[None, :] - points), t_left, t_right)
    t_best = jnp.where(ok, t_best, 0.0)
    return points + t_best[:, None] * directions, ok


def _program2(points, directions, valid, opt, radius, direction_opt: bool, eps):
    """RVO2's two-dimensional program: lines in order, re-solved on each violated one.

    Returns (v (2,), fail (): index of the first line whose program is empty, K if none). On
    failure v is the solution over the lines before it.
    """
    k = points.shape[0]
    if direction_opt:
        start = opt * radius
    else:
        n = _norm(opt)
        start = jnp.where(n > radius, opt * (radius / jnp.where(n > 0.0, n, 1.0)), opt)
    line_v, line_ok = _line_programs(points, directions, valid, opt, radius, direction_opt, eps)

    def body(carry, i):
        v, fail = carry
        open_ = fail == k
        violated = open_ & valid[i] & (_det(directions[i], points[i] - v) > 0.0)
        v = jnp.where(violated & line_ok[i], line_v[i], v)
        fail = jnp.where(violated & ~line_ok[i], i, fail)
        return (v, fail), None

    start = start.astype(points.dtype)
    (v, fail), _ = jax.lax.scan(body, (start, jnp.asarray(k, jnp.int32)),
                                jnp.arange(k, dtype=jnp.int32))
    return v, fail


def _program3(points, directions, valid, begin, v, radius, eps):
    """RVO2's third program: from line `begin` on, the velocity in the disc minimising the
    largest penetration det(direction, point - v) over all valid lines. v (2,) the start.

    For each line i, the program on the lines of equal penetration with every earlier line
    (maximising progress into i's side) does not depend on the running solution: all K are
    solved side by side, then one pass over the lines picks them up as RVO2 does."""
    k = points.shape[0]
    idx = jnp.arange(k, dtype=jnp.int32)

    def candidate(i):
        d_i, p_i = directions[i], points[i]
        det_ij = _det(d_i[None, :], directions)  # (K,) over j
        parallel = jnp.abs(det_ij) <= eps
        same = parallel & (_dot(d_i[None, :], directions) > 0.0)
        along = _det(directions, p_i[None, :] - points) / jnp.where(parallel, 1.0, det_ij)
        proj_p = jnp.where(parallel[:, None], 0.5 * (p_i[None, :] + points),
                           p_i[None, :] + along[:, None] * d_i[None, :])
        proj_d, _ = _safe_unit(directions - d_i[None, :], jnp.zeros(2, points.dtype))
        proj_valid = valid & (idx < i) & ~same
        opt = jnp.stack([-d_i[1], d_i[0]])
        cand, fail = _program2(proj_p, proj_d, proj_valid, opt, radius, True, eps)
        return cand, fail == k

    cands, oks = jax.vmap(candidate)(idx)

    def body(carry, i):
        v, distance = carry
        d_i, p_i = directions[i], points[i]
        enter = (i >= begin) & valid[i] & (_det(d_i, p_i - v) > distance)
        v = jnp.where(enter & oks[i], cands[i], v)
        distance = jnp.where(enter, _det(d_i, p_i - v), distance)
        return (v, distance), None

    (v, _), _ = jax.lax.scan(body, (v.astype(points.dtype), jnp.zeros((), points.dtype)), idx)
    return v


def solve(points: jax.Array, directions: jax.Array, valid: jax.Array, *, preferred: jax.Array,
          max_speed: jax.Array, epsilon: float = 1e-5) -> jax.Array:
    """One agent's ORCA velocity: nearest to `preferred` inside every valid half-plane and
    |v| <= max_speed, else the least-penetration velocity in the disc.

    points, directions (K, 2) (permitted side: det(direction, point - v) <= 0), valid (K,) bool,
    preferred (2,) m/s, max_speed () m/s. Returns (2,) m/s.
    """
    if points.shape[0] == 0:
        n = _norm(preferred)
        return jnp.where(n > max_speed, preferred * max_speed / jnp.where(n > 0, n, 1.0),
                         preferred)
    v, fail = _program2(points, directions, valid, preferred, max_speed, False, epsilon)
    v3 = _program3(points, directions, valid, fail, v, max_speed, epsilon)
    return jnp.where(fail < points.shape[0], v3, v)


# ----------------------------------------------------------------------------- crowd


def new_velocities(state: CrowdState, robot_position=None, robot_velocity=None,
                   config: ORCAConfig = ORCAConfig(), robot_mask=True) -> jax.Array:
    """Every pedestrian's ORCA velocity (P, 2) m/s; masked pedestrians keep their velocity.

    robot_position, robot_velocity: (2,) or None; the robot is an agent only when
    config.robot_visible and robot_mask (bool ()).
    """
    pos, vel, mask = state.positions, state.velocities, state.mask
    n_peds = pos.shape[0]
    if n_peds == 0:
        return vel
    dtype = pos.dtype
    src_pos, src_vel, src_mask = pos, vel, mask
    src_radius = jnp.full((n_peds,), config.orca_radius, dtype)
    if config.robot_visible and robot_position is not None:
        rp = jnp.asarray(robot_position, dtype).reshape(1, 2)
        rv = (jnp.zeros_like(rp) if robot_velocity is None
              else jnp.asarray(robot_velocity, dtype).reshape(1, 2))
        src_pos = jnp.concatenate([pos, rp])
        src_vel = jnp.concatenate([vel, rv])
        src_mask = jnp.concatenate([mask, jnp.asarray(robot_mask, bool).reshape(1)])
        src_radius = jnp.concatenate(
            [src_radius, jnp.full((1,), config.robot_radius + config.radius_margin, dtype)])
    n_src = src_pos.shape[0]
    k = min(config.max_neighbours, n_src)

    rel_pos = src_pos[None, :, :] - pos[:, None, :]  # (P, S, 2), p_b - p_a
    dist_sq = jnp.sum(rel_pos * rel_pos, -1)
    eligible = (src_mask[None, :] & ~jnp.eye(n_peds, n_src, dtype=bool)
                & (dist_sq < config.neighbour_distance ** 2))
    if k > 0:
        _, nb = jax.lax.top_k(jnp.where(eligible, -dist_sq, -jnp.inf), k)  # (P, K) nearest
        nb_valid = jnp.take_along_axis(eligible, nb, axis=1)
    else:
        nb = jnp.zeros((n_peds, 0), jnp.int32)
        nb_valid = jnp.zeros((n_peds, 0), bool)
    nb_pos = jnp.take_along_axis(rel_pos, nb[..., None], axis=1)  # (P, K, 2)
    nb_rel_vel = vel[:, None, :] - src_vel[nb]
    combined = config.orca_radius + src_radius[nb]
    tie = jnp.where(jnp.arange(n_peds)[:, None] < nb, 1.0, -1.0).astype(dtype)
    points, directions = half_planes(
        nb_pos, nb_rel_vel, velocity=jnp.broadcast_to(vel[:, None, :], nb_pos.shape),
        combined_radius=combined, tie=tie, time_horizon=config.time_horizon, dt=config.dt)
    preferred = preferred_velocities(state, config)
    max_speed = config.max_speed_factor * state.desired_speed
    solver = lambda p, d, m, pref, vmax: solve(p, d, m, preferred=pref, max_speed=vmax,
                                               epsilon=config.epsilon)
    v_new = jax.vmap(solver)(points, directions, nb_valid, preferred, max_speed)
    return jnp.where(mask[:, None], v_new, vel)


def step(state: CrowdState, robot_position=None, robot_velocity=None,
         config: ORCAConfig = ORCAConfig(), robot_mask=True) -> CrowdState:
    """One ORCA step of config.dt (velocity = new velocity, position += dt velocity); masked
    pedestrians are left unchanged. The same call as shine_sim.social_force.step."""
    v_new = new_velocities(state, robot_position, robot_velocity, config, robot_mask)
    m = state.mask[:, None]
    return state.replace(positions=jnp.where(m, state.positions + config.dt * v_new,
                                             state.positions),
                         velocities=v_new)
