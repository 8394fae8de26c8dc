"""Per-episode metrics of the corridor benchmark (Tables II and III; docs/metrics.md), in jax.

Input: any object with the attributes of `shine_sim.env.Trajectory` (duck typing; T control steps,
P pedestrian slots, a batch adds a leading axis E to every field): robot_pose (T+1, 3)
[x, y, psi]; robot_velocity (T+1, 2) [v, omega] (measured, body frame); command (T, 2)
[v, omega]; pedestrian_positions / pedestrian_velocities (T+1, P, 2); pedestrian_mask (P,);
goal (2,); active (T+1,); reached_goal, collided, timed_out () bool; end_step () int32.

Which samples count ("the active steps"): row r of the logs is part of the episode iff
r <= end_step and (r == 0 or active[r-1]), i.e. the initial state and every state produced by a
step taken while the episode ran, up to the terminal state. This holds whether or not the env
marks the terminal row itself active; frozen or garbage rows after the end (even NaN) are
ignored. With n = the last episode row, transitions are k = 0..n-1 and the duration is n dt.

Per-episode metrics (`episode_metrics`, jit/vmap-able; `batch_metrics` for (E, ...) inputs):
- success = reached_goal and not collided; collision = collided; timeout = not collided and
  (timed_out or not reached_goal): the three outcomes are exclusive and exhaustive (an episode
  still running at the end of the log counts as a timeout).
- path_length (m) = sum_k |p_{k+1} - p_k| over the transitions.
- time_to_goal (s) = n dt, the episode duration; it is the time to goal of a successful episode
  and `shine_sim.evaluation.reports.summarize` averages it over successful episodes only.
- avg_speed (m/s) = path_length / (n dt) (0 if n = 0).
- path_irregularity (rad/m) = sum_k |wrap(psi_{k+1} - psi_k)| / path_length, wrap to (-pi, pi],
  psi the robot's pose heading (for a differential drive it is the direction of travel); 0 when
  the path length is below 1e-6 m (turning on the spot is undefined per metre, reported as 0).
- avg_angular_velocity (rad/s) = mean |omega| over the episode rows 0..n.
- avg_acceleration (m/s^2) = mean |dv/dt|, dv/dt = (v_{k+1} - v_k) / dt over the transitions;
  avg_jerk (m/s^3) = mean |d2v/dt2|, (v_{k+2} - 2 v_{k+1} + v_k) / dt^2 over k = 0..n-2; v the
  forward speed. Source (`MetricsConfig.motion_source`): "measured" (default) the logged robot
  velocity (what the robot did, at 20 Hz); "command" the commanded (v, omega) of steps 0..n-1.
  An empty mean (too few samples, e.g. a collision at step 1) is 0, never NaN.

- active_collision / passive_collision: a collision split by what the robot did: active
  when, at the contact row, its velocity toward the nearest present pedestrian exceeds
  `active_speed` (0.1 m/s: it drove into them), passive otherwise (stopped, or hit from behind
  or the side while moving away).

Passing behaviour (Table III), per present pedestrian the robot comes within `encounter_radius`
(default 2.0 m, centre distance, "a few metres") at some episode row; the encounter window is
those rows. The pedestrian frame: origin at the pedestrian, x' along its walking direction u =
its mean velocity over the window, normalised (a pedestrian slower than `min_pedestrian_speed`
is taken to face the robot: u = minus the robot's mean heading over the window); y' = cross(u,
robot - pedestrian) > 0 on the pedestrian's left.
- left / right: the side of the pedestrian the robot is on at the closest approach (the row of
  minimum distance), seen along the pedestrian's walking direction: left iff y' >= 0.
  (In a head-on pass this equals the side of the robot the pedestrian is on.)
- before / after: where the robot crosses the pedestrian's line of motion (y' changes sign
  between two consecutive window rows; x' linearly interpolated at y' = 0; the crossing nearest
  in time to the closest approach): before iff x' > 0 (ahead of the pedestrian: the robot goes
  first), after iff x' < 0 (behind: the pedestrian goes first). If the robot never crosses that
  line in the window (parallel passes: head-on or overtaking), the sign of x' at the closest
  approach decides (near-symmetric for exactly head-on passes).

Guidance counts (`episode_guidance`, `batch_guidance`; their statistics:
shine_sim.evaluation.reports), for planners that choose among guidance classes (Guidance-MPCC,
SHINE). A replan is a control step taken while the episode ran (transition k above, k = 0..n-1);
per-step fields of the Trajectory: n_classes, has_class, class_changed, class_lost (the class
followed before is known but no candidate continues it), differs_from_len (the
followed class is not J_len's choice: the valid candidate of least guidance length, no consistency
factor or dwell) and selected_h (the followed class differs from the straight line when some H !=
0).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

PASSING_KEYS = ("left", "right", "before", "after")
EPISODE_KEYS = ("success", "collision", "timeout", "path_length", "time_to_goal", "avg_speed",
                "path_irregularity", "avg_angular_velocity", "avg_acceleration", "avg_jerk",
                "n_encounters", "n_left", "n_right", "n_before", "n_after",
                "active_collision", "passive_collision")
GUIDANCE_EPISODE_KEYS = ("n_replans", "n_classes_total", "n_multi_class", "n_with_class",
                         "n_differs_from_len", "n_differs_from_straight", "n_class_changes",
                         "n_class_lost")
GUIDANCE_FIELDS = ("active", "end_step", "selected_h", "has_class", "class_changed", "class_lost",
                   "n_classes", "differs_from_len")
TRAJECTORY_FIELDS = ("robot_pose", "robot_velocity", "command", "pedestrian_positions",
                     "pedestrian_velocities", "pedestrian_mask", "goal", "active",
                     "reached_goal", "collided", "timed_out", "end_step")


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Metric options (SI units)."""

    encounter_radius: float = 2.0  # m, robot-pedestrian centre distance that makes an encounter
    min_pedestrian_speed: float = 0.1  # m/s, slower pedestrians face the robot (passing frame)
    motion_source: str = "measured"  # "measured" (robot_velocity) | "command"
    min_path_length: float = 1e-6  # m, below it the path irregularity is 0
    #: m/s: a contact is active when the robot moved toward the person faster than this
    active_speed: float = 0.1

    def __post_init__(self):
        if self.motion_source not in ("measured", "command"):
            raise ValueError(f"motion_source must be 'measured' or 'command', "
                             f"got {self.motion_source!r}")


def valid_rows(active: jax.Array, end_step: jax.Array) -> jax.Array:
    """Episode rows (T+1,) bool: r <= end_step and (r == 0 or active[r-1]); see the docstring."""
    active = jnp.asarray(active, bool)
    rows = jnp.arange(active.shape[-1])
    produced = jnp.concatenate([jnp.ones(active.shape[:-1] + (1,), bool), active[..., :-1]], -1)
    return produced & (rows <= jnp.asarray(end_step)[..., None])


def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of x where mask (0 when empty); NaNs outside the mask are ignored."""
    total = jnp.sum(jnp.where(mask, x, 0.0))
    return total / jnp.maximum(jnp.sum(mask), 1)


def _safe_unit(v: jax.Array, eps: float = 1e-9) -> tuple[jax.Array, jax.Array]:
    """(unit vector, norm) of v (..., 2); zero vector where the norm is below eps."""
    norm = jnp.sqrt(jnp.sum(v * v, -1))
    safe = jnp.where(norm > eps, norm, 1.0)
    return jnp.where((norm > eps)[..., None], v / safe[..., None], 0.0), norm


def _cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _passing_one(robot_xy, robot_psi, ped_xy, ped_vel, present, rows, config: MetricsConfig):
    """Passing classification of one pedestrian: (encountered, left, before) () bool each.

    robot_xy (T+1, 2), robot_psi (T+1,), ped_xy / ped_vel (T+1, 2), present (), rows (T+1,).
    """
    rel = jnp.where(rows[:, None], robot_xy - ped_xy, 0.0)
    dist = jnp.sqrt(jnp.sum(rel * rel, -1))
    window = rows & present & (dist <= config.encounter_radius)
    encountered = jnp.any(window)
    k_star = jnp.argmin(jnp.where(window, dist, jnp.inf))

    mean_vel = jnp.sum(jnp.where(window[:, None], ped_vel, 0.0), 0) / jnp.maximum(
        jnp.sum(window), 1)
    u_ped, speed = _safe_unit(mean_vel)
    heading = jnp.stack([jnp.cos(robot_psi), jnp.sin(robot_psi)], -1)
    u_robot, _ = _safe_unit(jnp.sum(jnp.where(window[:, None], heading, 0.0), 0))
    u_robot = jnp.where(jnp.any(u_robot != 0.0), u_robot, jnp.array([1.0, 0.0]))
    u = jnp.where(speed >= config.min_pedestrian_speed, u_ped, -u_robot)

    along = rel @ u  # x' (T+1,)
    lateral = _cross(u, rel)  # y' (T+1,), > 0: robot on the pedestrian's left
    left = lateral[k_star] >= 0.0

    side = lateral > 0.0
    crossing = window[:-1] & window[1:] & (side[:-1] != side[1:])
    y0, y1 = lateral[:-1], lateral[1:]
    denom = jnp.where(crossing, y0 - y1, 1.0)
    frac = jnp.clip(jnp.where(crossing, y0 / denom, 0.0), 0.0, 1.0)
    along_cross = along[:-1] + frac * (along[1:] - along[:-1])
    steps = jnp.arange(crossing.shape[0])
    k_cross = jnp.argmin(jnp.where(crossing, jnp.abs(steps + frac - k_star), jnp.inf))
    before = jnp.where(jnp.any(crossing), along_cross[k_cross] > 0.0, along[k_star] > 0.0)
    return encountered, left & encountered, before & encountered


def _passing_all(robot_xy, robot_psi, ped_xy, ped_vel, ped_mask, rows, config):
    """_passing_one over pedestrians: ped_xy / ped_vel (T+1, P, 2), ped_mask (P,) -> dict."""
    fn = jax.vmap(partial(_passing_one, config=config), in_axes=(None, None, 1, 1, 0, None))
    enc, left, before = fn(robot_xy, robot_psi, ped_xy, ped_vel, jnp.asarray(ped_mask, bool), rows)
    return {"encountered": enc, "left": left, "right": enc & ~left, "before": before,
            "after": enc & ~before}


def passing(traj: Any, config: MetricsConfig = MetricsConfig()) -> dict[str, jax.Array]:
    """Per-pedestrian passing behaviour of one episode: dict of (P,) bool arrays.

    Keys: encountered, left, right, before, after (the last four False where not encountered).
    """
    rows = valid_rows(traj.active, traj.end_step)
    pose = jnp.asarray(traj.robot_pose)
    return _passing_all(pose[:, :2], pose[:, 2], jnp.asarray(traj.pedestrian_positions),
                        jnp.asarray(traj.pedestrian_velocities), traj.pedestrian_mask, rows, config)


def path_passing(path: jax.Array, pedestrians: jax.Array, mask: jax.Array, dt: float, *,
                 config: MetricsConfig = MetricsConfig()) -> dict[str, jax.Array]:
    """Passing behaviour of a sampled path against pedestrians sampled at the same times.

    path (T+1, 2) m; pedestrians (P, T+1, 2) m; mask (P,) bool; dt s between samples. Headings
    and pedestrian velocities come from forward differences (the last sample repeats the one
    before). Same keys and rules as `passing`; every row counts.
    """
    def forward(x):
        d = jnp.diff(x, axis=-2)
        return jnp.concatenate([d, d[..., -1:, :]], -2) / dt

    heading = forward(path)
    psi = jnp.arctan2(heading[:, 1], heading[:, 0])
    rows = jnp.ones(path.shape[0], bool)
    return _passing_all(path, psi, jnp.swapaxes(pedestrians, 0, 1),
                        jnp.swapaxes(forward(pedestrians), 0, 1), mask, rows, config)


def episode_metrics(traj: Any, dt: float = 0.05,
                    config: MetricsConfig = MetricsConfig()) -> dict[str, jax.Array]:
    """Metrics of one episode (module docstring): dict of scalars, keys EPISODE_KEYS.

    traj: a Trajectory-like object of one episode; dt (s) the control period.
    """
    rows = valid_rows(traj.active, traj.end_step)
    trans = rows[1:] & rows[:-1]  # (T,) transitions k -> k+1
    n_steps = jnp.sum(trans)
    duration = n_steps * dt

    pose = jnp.asarray(traj.robot_pose, jnp.float32)
    step = pose[1:, :2] - pose[:-1, :2]
    step_len = jnp.sqrt(jnp.sum(jnp.where(trans[:, None], step, 0.0) ** 2, -1))
    path_length = jnp.sum(jnp.where(trans, step_len, 0.0))
    dpsi = pose[1:, 2] - pose[:-1, 2]
    turn = jnp.sum(jnp.where(trans, jnp.abs(jnp.arctan2(jnp.sin(dpsi), jnp.cos(dpsi))), 0.0))
    moved = path_length > config.min_path_length
    irregularity = jnp.where(moved, turn / jnp.where(moved, path_length, 1.0), 0.0)
    avg_speed = path_length / jnp.maximum(duration, 1e-12)

    if config.motion_source == "measured":
        vel, vmask = jnp.asarray(traj.robot_velocity, jnp.float32), rows
    else:
        vel, vmask = jnp.asarray(traj.command, jnp.float32), trans
    v, omega = vel[:, 0], vel[:, 1]
    amask = vmask[1:] & vmask[:-1]
    accel = jnp.where(amask, (v[1:] - v[:-1]) / dt, 0.0)
    jmask = amask[1:] & amask[:-1]
    jerk = jnp.where(jmask, (accel[1:] - accel[:-1]) / dt, 0.0)

    reached = jnp.asarray(traj.reached_goal, bool)
    collided = jnp.asarray(traj.collided, bool)
    timed_out = jnp.asarray(traj.timed_out, bool)
    pas = passing(traj, config)
    count = lambda x: jnp.sum(x).astype(jnp.int32)
    # The contact: the nearest present pedestrian at the last row; active when the robot's
    # velocity toward them exceeds active_speed (it drove into them), else passive.
    end = jnp.clip(jnp.asarray(traj.end_step), 0, pose.shape[0] - 1)
    peds = jnp.asarray(traj.pedestrian_positions, jnp.float32)[end]  # (P, 2)
    offset = peds - pose[end, :2]
    dist2 = jnp.where(jnp.asarray(traj.pedestrian_mask, bool), jnp.sum(offset * offset, -1),
                      jnp.inf)
    near = offset[jnp.argmin(dist2)] if offset.shape[0] else jnp.zeros(2, jnp.float32)
    heading = jnp.stack([jnp.cos(pose[end, 2]), jnp.sin(pose[end, 2])])
    toward = jnp.asarray(traj.robot_velocity, jnp.float32)[end, 0] * jnp.dot(heading, near) / (
        jnp.sqrt(jnp.sum(near * near)) + 1e-9)
    active = collided & (toward > config.active_speed)
    return {
        "success": reached & ~collided,
        "collision": collided,
        "timeout": ~collided & (timed_out | ~reached),
        "path_length": path_length,
        "time_to_goal": duration,
        "avg_speed": avg_speed,
        "path_irregularity": irregularity,
        "avg_angular_velocity": _masked_mean(jnp.abs(omega), vmask),
        "avg_acceleration": _masked_mean(jnp.abs(accel), amask),
        "avg_jerk": _masked_mean(jnp.abs(jerk), jmask),
        "n_encounters": count(pas["encountered"]),
        "n_left": count(pas["left"]),
        "n_right": count(pas["right"]),
        "n_before": count(pas["before"]),
        "n_after": count(pas["after"]),
        "active_collision": active,
        "passive_collision": collided & ~active,
    }


def _trajectory_fields(traj: Any) -> dict[str, jax.Array]:
    return {name: jnp.asarray(getattr(traj, name)) for name in TRAJECTORY_FIELDS}


class _Fields:
    """Attribute view of a dict (lets vmap map over plain dicts of Trajectory fields)."""

    def __init__(self, fields: Mapping[str, Any]):
        self.__dict__.update(fields)


@partial(jax.jit, static_argnames=("dt", "config"))
def _batch(fields, dt, config):
    return jax.vmap(lambda f: episode_metrics(_Fields(f), dt, config))(fields)


def batch_metrics(trajs: Any, dt: float = 0.05,
                  config: MetricsConfig = MetricsConfig()) -> dict[str, np.ndarray]:
    """`episode_metrics` of a batch (every field with a leading axis E): dict of (E,) arrays."""
    out = _batch(_trajectory_fields(trajs), float(dt), config)
    return {k: np.asarray(v) for k, v in out.items()}


def guidance_counts(*, replan: jax.Array, n_classes: jax.Array, has_class: jax.Array,
                    differs_from_len: jax.Array, differs_from_straight: jax.Array,
                    class_changed: jax.Array, class_lost: jax.Array) -> dict[str, jax.Array]:
    """Guidance counts of one episode from per-step arrays (..., T) (leading axes kept).

    replan bool: the steps taken while the episode ran (the only ones counted); n_classes int
    valid guidance classes; has_class, differs_from_len, differs_from_straight, class_changed
    bool (the two "differs" counted where has_class); class_lost bool. Returns int32 (...)
    arrays, keys
    GUIDANCE_EPISODE_KEYS.
    """
    replan = jnp.asarray(replan, bool)
    with_class = replan & jnp.asarray(has_class, bool)
    count = lambda x: jnp.sum(x, -1).astype(jnp.int32)  # noqa: E731
    return {"n_replans": count(replan),
            "n_classes_total": count(jnp.where(replan, jnp.asarray(n_classes, jnp.int32), 0)),
            "n_multi_class": count(replan & (jnp.asarray(n_classes) > 1)),
            "n_with_class": count(with_class),
            "n_differs_from_len": count(with_class & jnp.asarray(differs_from_len, bool)),
            "n_differs_from_straight": count(with_class
                                             & jnp.asarray(differs_from_straight, bool)),
            "n_class_changes": count(replan & jnp.asarray(class_changed, bool)),
            "n_class_lost": count(replan & jnp.asarray(class_lost, bool))}


def episode_guidance(traj: Any) -> dict[str, jax.Array]:
    """`guidance_counts` of one episode of a Trajectory-like object (fields GUIDANCE_FIELDS;
    replans: the transitions of `valid_rows`; straight: selected_h (T, P) all zero)."""
    rows = valid_rows(traj.active, traj.end_step)
    h = jnp.asarray(traj.selected_h)
    return guidance_counts(replan=rows[1:] & rows[:-1], n_classes=traj.n_classes,
                           has_class=traj.has_class, differs_from_len=traj.differs_from_len,
                           differs_from_straight=jnp.any((h != 0) & jnp.isfinite(h), -1),
                           class_changed=traj.class_changed, class_lost=traj.class_lost)


@jax.jit
def _batch_guidance(fields):
    return jax.vmap(lambda f: episode_guidance(_Fields(f)))(fields)


def batch_guidance(trajs: Any) -> dict[str, np.ndarray]:
    """`episode_guidance` of a batch (leading axis E): dict of (E,) int32 arrays."""
    fields = {name: jnp.asarray(getattr(trajs, name)) for name in GUIDANCE_FIELDS}
    return {k: np.asarray(v) for k, v in _batch_guidance(fields).items()}
