"""Episode metrics of the corridor benchmark (Tables II and III; docs/metrics.md).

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
  and `summarize` averages it over successful episodes only.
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

Guidance statistics (`episode_guidance`, `batch_guidance`, `summarize_guidance`), for planners
that choose among guidance classes (Guidance-MPCC, SHINE). A replan is a control step taken
while the episode ran (transition k above, k = 0..n-1); per-step fields of the Trajectory:
n_classes, has_class, class_changed, differs_from_len (the followed class is not J_len's choice:
the valid candidate of least guidance length, no consistency factor or dwell) and selected_h
(the followed class differs from the straight line when some H != 0).
- classes_per_replan = sum n_classes / replans; multi_class_share = replans with > 1 class /
  replans; differs_from_len_share, differs_from_straight_share = such replans / replans that
  follow a class (has_class), all pooled over the episodes' replans;
  class_changes_per_episode = mean over episodes of the class_changed steps.
- 95% intervals are clustered by episode (replans of one episode are not independent): the
  pooled ratios get the ratio estimator's linearised (cluster-robust) standard error over
  episodes, se = sqrt(sum_e (y_e - R x_e)^2 / (E (E - 1))) / mean_e x_e, with the Student t
  quantile of E - 1 degrees of freedom (`ratio_interval`), clipped to [0, 1] for shares and at 0
  for classes per replan; the changes per episode get `mean_interval`. The interval has zero
  width when every episode has the same ratio (e.g. no replan ever differs): a lower bound on
  the uncertainty of rare events.

Aggregation (numpy; `summarize`, `table2`, `results_json`, `to_csv`, `markdown_tables`):
- rates (success, collision, timeout, passing fractions): 95% Wilson score intervals; passing
  fractions pool the encounters of all episodes (all outcomes), so their intervals treat
  encounters as independent (approximate).
- means: 95% Student t intervals, mean +- t_{0.975, n-1} s / sqrt(n) (t quantile: exact for
  n - 1 <= 2, else a Cornish-Fisher expansion, error < 4e-3), the lower bound clipped at 0 (all
  these metrics are non-negative); n = 1 gives no interval (None).
- motion metrics (path length ... jerk) are averaged over successful episodes (as the paper's
  Table II; `motion_over="all"` uses every episode); time to goal always over successes.
- relative values divide by the reference planner's mean (Social Force robot by default);
  success, collision and timeout rates stay absolute. NaN (no sample) becomes null in JSON.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import statistics
from collections.abc import Callable, Mapping
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import atomic

RATE_METRICS = ("success_rate", "collision_rate", "timeout_rate")
MOTION_METRICS = ("path_length", "time_to_goal", "avg_speed", "path_irregularity",
                  "avg_angular_velocity", "avg_acceleration", "avg_jerk")
TABLE_METRICS = RATE_METRICS + MOTION_METRICS
PASSING_KEYS = ("left", "right", "before", "after")
EPISODE_KEYS = ("success", "collision", "timeout", "path_length", "time_to_goal", "avg_speed",
                "path_irregularity", "avg_angular_velocity", "avg_acceleration", "avg_jerk",
                "n_encounters", "n_left", "n_right", "n_before", "n_after")
GUIDANCE_KEYS = ("classes_per_replan", "multi_class_share", "differs_from_len_share",
                 "differs_from_straight_share", "class_changes_per_episode")
GUIDANCE_EPISODE_KEYS = ("n_replans", "n_classes_total", "n_multi_class", "n_with_class",
                         "n_differs_from_len", "n_differs_from_straight", "n_class_changes")
GUIDANCE_FIELDS = ("active", "end_step", "selected_h", "has_class", "class_changed", "n_classes",
                   "differs_from_len")
GUIDANCE_LABELS = {"classes_per_replan": "classes per replan",
                   "multi_class_share": "replans with > 1 class",
                   "differs_from_len_share": "differs from J_len",
                   "differs_from_straight_share": "differs from straight",
                   "class_changes_per_episode": "class changes per episode"}
TRAJECTORY_FIELDS = ("robot_pose", "robot_velocity", "command", "pedestrian_positions",
                     "pedestrian_velocities", "pedestrian_mask", "goal", "active",
                     "reached_goal", "collided", "timed_out", "end_step")

# Our planner names -> the paper's column names.
PLANNER_LABELS = {"social_force": "Social Force", "lmpcc": "LMPCC", "gmpcc": "Guidance-MPCC",
                  "shine": "SHINE"}

# Table II (corridor, 50 scenarios): rates absolute, other rows / the Social Force robot's.
PAPER_TABLE2 = {
    "Social Force": {"success_rate": 0.74, "collision_rate": 0.26, "path_length": 1.000,
                     "time_to_goal": 1.000, "avg_speed": 1.000, "path_irregularity": 1.000,
                     "avg_angular_velocity": 1.000, "avg_acceleration": 1.000,
                     "avg_jerk": 1.000},
    "DRL": {"success_rate": 0.90, "collision_rate": 0.10, "path_length": 1.014,
            "time_to_goal": 0.997, "avg_speed": 1.005, "path_irregularity": 2.093,
            "avg_angular_velocity": 2.662, "avg_acceleration": 1.537, "avg_jerk": 1.673},
    "LMPCC": {"success_rate": 0.98, "collision_rate": 0.02, "path_length": 1.010,
              "time_to_goal": 1.052, "avg_speed": 0.968, "path_irregularity": 0.793,
              "avg_angular_velocity": 0.389, "avg_acceleration": 1.116, "avg_jerk": 1.080},
    "SHINE": {"success_rate": 0.98, "collision_rate": 0.02, "path_length": 1.009,
              "time_to_goal": 1.003, "avg_speed": 1.010, "path_irregularity": 0.814,
              "avg_angular_velocity": 0.311, "avg_acceleration": 0.805, "avg_jerk": 0.760},
}
# Table III (real pedestrians): fractions of encounters.
PAPER_TABLE3 = {
    "Guidance-MPCC": {"left": 0.437, "right": 0.563, "before": 0.596, "after": 0.404},
    "SHINE": {"left": 0.463, "right": 0.538, "before": 0.329, "after": 0.671},
}
COLUMN_ORDER = ("Social Force", "DRL", "LMPCC", "Guidance-MPCC", "SHINE")  # table columns
METRIC_LABELS = {"success_rate": "success rate (up)", "collision_rate": "collision rate (down)",
                 "timeout_rate": "timeout rate", "path_length": "avg path length",
                 "time_to_goal": "avg time to goal", "avg_speed": "avg speed (up)",
                 "path_irregularity": "path irregularity",
                 "avg_angular_velocity": "avg angular velocity",
                 "avg_acceleration": "avg acceleration", "avg_jerk": "avg jerk"}


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Metric options (SI units)."""

    encounter_radius: float = 2.0  # m, robot-pedestrian centre distance that makes an encounter
    min_pedestrian_speed: float = 0.1  # m/s, slower pedestrians face the robot (passing frame)
    motion_source: str = "measured"  # "measured" (robot_velocity) | "command"
    min_path_length: float = 1e-6  # m, below it the path irregularity is 0

    def __post_init__(self):
        if self.motion_source not in ("measured", "command"):
            raise ValueError(f"motion_source must be 'measured' or 'command', "
                             f"got {self.motion_source!r}")


# ----------------------------------------------------------------------------- per episode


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


def path_passing(path: jax.Array, pedestrians: jax.Array, mask: jax.Array, dt: float,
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
                    class_changed: jax.Array) -> dict[str, jax.Array]:
    """Guidance counts of one episode from per-step arrays (..., T) (leading axes kept).

    replan bool: the steps taken while the episode ran (the only ones counted); n_classes int
    valid guidance classes; has_class, differs_from_len, differs_from_straight, class_changed
    bool (the two "differs" counted where has_class). Returns int32 (...) arrays, keys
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
            "n_class_changes": count(replan & jnp.asarray(class_changed, bool))}


def episode_guidance(traj: Any) -> dict[str, jax.Array]:
    """`guidance_counts` of one episode of a Trajectory-like object (fields GUIDANCE_FIELDS;
    replans: the transitions of `valid_rows`; straight: selected_h (T, P) all zero)."""
    rows = valid_rows(traj.active, traj.end_step)
    h = jnp.asarray(traj.selected_h)
    return guidance_counts(replan=rows[1:] & rows[:-1], n_classes=traj.n_classes,
                           has_class=traj.has_class, differs_from_len=traj.differs_from_len,
                           differs_from_straight=jnp.any((h != 0) & jnp.isfinite(h), -1),
                           class_changed=traj.class_changed)


@jax.jit
def _batch_guidance(fields):
    return jax.vmap(lambda f: episode_guidance(_Fields(f)))(fields)


def batch_guidance(trajs: Any) -> dict[str, np.ndarray]:
    """`episode_guidance` of a batch (leading axis E): dict of (E,) int32 arrays."""
    fields = {name: jnp.asarray(getattr(trajs, name)) for name in GUIDANCE_FIELDS}
    return {k: np.asarray(v) for k, v in _batch_guidance(fields).items()}


# ----------------------------------------------------------------------------- statistics


def t_quantile(p: float, df: int) -> float:
    """Student t quantile (exact for df <= 2, Cornish-Fisher expansion otherwise)."""
    if df < 1:
        raise ValueError("df must be >= 1")
    if df == 1:
        return math.tan(math.pi * (p - 0.5))
    if df == 2:
        return (2 * p - 1) / math.sqrt(2 * p * (1 - p))
    z = statistics.NormalDist().inv_cdf(p)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / df + g2 / df**2 + g3 / df**3 + g4 / df**4


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate k / n (NaNs when n = 0)."""
    if n <= 0:
        return (math.nan, math.nan)
    z = statistics.NormalDist().inv_cdf(0.5 + level / 2)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k <= 0 else max(0.0, centre - half)
    hi = 1.0 if k >= n else min(1.0, centre + half)
    return (lo, hi)


def mean_interval(x: np.ndarray, level: float = 0.95) -> tuple[float, tuple[float, float]]:
    """(mean, Student t interval) of samples x (NaN mean when empty, NaN interval when n < 2)."""
    x = np.asarray(x, np.float64)
    n = x.size
    if n == 0:
        return math.nan, (math.nan, math.nan)
    mean = float(np.mean(x))
    if n < 2:
        return mean, (math.nan, math.nan)
    half = t_quantile(0.5 + level / 2, n - 1) * float(np.std(x, ddof=1)) / math.sqrt(n)
    return mean, (mean - half, mean + half)


def ratio_interval(num: np.ndarray, den: np.ndarray, level: float = 0.95
                   ) -> tuple[float, tuple[float, float]]:
    """(sum num / sum den, interval) of a ratio pooled over E clusters (episodes): num, den (E,).

    The interval is R +- t_{level, E-1} se with the linearised (cluster-robust) standard error
    se = sqrt(sum_e (num_e - R den_e)^2 / (E (E - 1))) / mean(den). NaN value when sum den = 0,
    NaN interval when E < 2.
    """
    num, den = np.asarray(num, np.float64).reshape(-1), np.asarray(den, np.float64).reshape(-1)
    n, total = num.size, float(np.sum(den))
    if n == 0 or total <= 0:
        return math.nan, (math.nan, math.nan)
    ratio = float(np.sum(num)) / total
    if n < 2:
        return ratio, (math.nan, math.nan)
    se = math.sqrt(float(np.sum((num - ratio * den) ** 2)) / (n * (n - 1))) / (total / n)
    half = t_quantile(0.5 + level / 2, n - 1) * se
    return ratio, (ratio - half, ratio + half)


def summarize_guidance(per_episode: Mapping[str, Any], level: float = 0.95) -> dict[str, Any]:
    """Closed-loop guidance statistics of one planner (module docstring).

    per_episode: dict of (E,) counts (GUIDANCE_EPISODE_KEYS, e.g. from `batch_guidance`).
    Returns {key: value for GUIDANCE_KEYS, "ci95": {key: (lo, hi)}, "n_episodes", "n_replans",
    "n_replans_with_class"} (NaN where there is no sample).
    """
    ep = {k: np.asarray(per_episode[k], np.float64).reshape(-1) for k in GUIDANCE_EPISODE_KEYS}
    ratios = {"classes_per_replan": ("n_classes_total", "n_replans", math.inf),
              "multi_class_share": ("n_multi_class", "n_replans", 1.0),
              "differs_from_len_share": ("n_differs_from_len", "n_with_class", 1.0),
              "differs_from_straight_share": ("n_differs_from_straight", "n_with_class", 1.0)}
    clip = lambda x, hi: x if not math.isfinite(x) else min(max(x, 0.0), hi)  # noqa: E731
    out, ci = {}, {}
    for key, (num, den, hi) in ratios.items():
        out[key], (lo, up) = ratio_interval(ep[num], ep[den], level)
        ci[key] = (clip(lo, hi), clip(up, hi))
    out["class_changes_per_episode"], (lo, up) = mean_interval(ep["n_class_changes"], level)
    ci["class_changes_per_episode"] = (clip(lo, math.inf), up)
    out["ci95"] = ci
    out["n_episodes"] = int(ep["n_replans"].size)
    out["n_replans"] = int(np.sum(ep["n_replans"]))
    out["n_replans_with_class"] = int(np.sum(ep["n_with_class"]))
    return out


def summarize(per_episode: Mapping[str, Any], motion_over: str = "success") -> dict[str, Any]:
    """Means and 95% intervals of one planner's episodes.

    per_episode: dict of (E,) arrays (keys EPISODE_KEYS, e.g. from `batch_metrics`);
    motion_over: "success" (the paper's choice) or "all", the episodes the motion metrics average.
    Returns {"n_episodes", "n_success", "motion_over", "mean": {metric}, "ci95": {metric: (lo,
    hi)}, "n": {metric}, "passing": {left, right, before, after}, "passing_ci95", "n_encounters"}
    with metric in TABLE_METRICS (NaN where there is no sample).
    """
    if motion_over not in ("success", "all"):
        raise ValueError(f"motion_over must be 'success' or 'all', got {motion_over!r}")
    ep = {k: np.asarray(v).reshape(-1) for k, v in per_episode.items()}
    success = ep["success"].astype(bool)
    n_episodes = int(success.size)
    mean, ci, count = {}, {}, {}
    for rate, key in zip(RATE_METRICS, ("success", "collision", "timeout"), strict=True):
        k = int(np.sum(ep[key].astype(bool)))
        mean[rate] = k / n_episodes if n_episodes else math.nan
        ci[rate] = wilson_interval(k, n_episodes)
        count[rate] = n_episodes
    for metric in MOTION_METRICS:
        sel = success if (motion_over == "success" or metric == "time_to_goal") else \
            np.ones_like(success)
        mean[metric], (lo, hi) = mean_interval(ep[metric][sel])
        ci[metric] = (max(lo, 0.0) if math.isfinite(lo) else lo, hi)  # metrics are >= 0
        count[metric] = int(np.sum(sel))
    n_enc = int(np.sum(ep["n_encounters"]))
    fractions, fraction_ci = {}, {}
    for key in PASSING_KEYS:
        k = int(np.sum(ep[f"n_{key}"]))
        fractions[key] = k / n_enc if n_enc else math.nan
        fraction_ci[key] = wilson_interval(k, n_enc)
    return {"n_episodes": n_episodes, "n_success": int(np.sum(success)),
            "motion_over": motion_over, "mean": mean, "ci95": ci, "n": count,
            "passing": fractions, "passing_ci95": fraction_ci, "n_encounters": n_enc}


def table2(results: Mapping[str, Mapping[str, Any]],
           reference: str = "social_force") -> dict[str, dict[str, Any]]:
    """Table II values per planner: absolute and relative to the reference planner's mean.

    results: {planner: `summarize` output}. Returns {planner: {"absolute": {metric},
    "relative": {metric}, "ci95": {metric: (lo, hi)}, "relative_ci95": {metric: (lo, hi)}}};
    rates stay absolute in "relative"; NaN where the reference is missing or its mean is 0.
    """
    ref = results.get(reference)
    out = {}
    for name, summary in results.items():
        absolute = dict(summary["mean"])
        rel, rel_ci = {}, {}
        for metric in TABLE_METRICS:
            lo, hi = summary["ci95"][metric]
            if metric in RATE_METRICS:
                rel[metric], rel_ci[metric] = absolute[metric], (lo, hi)
                continue
            base = ref["mean"][metric] if ref is not None else math.nan
            scale = 1.0 / base if (math.isfinite(base) and base != 0.0) else math.nan
            rel[metric] = absolute[metric] * scale
            rel_ci[metric] = (lo * scale, hi * scale)
        out[name] = {"absolute": absolute, "relative": rel, "ci95": dict(summary["ci95"]),
                     "relative_ci95": rel_ci}
    return out


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of b vs c discordant pairs (binomial, p = 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired_outcomes(per_episode: Mapping[str, Mapping[str, Any]],
                    target: str) -> dict[str, dict[str, Any]]:
    """Success of `target` against each other planner on the same episodes (paired).

    per_episode: {planner: dict of (E,) arrays (EPISODE_KEYS)}, every planner on the same E
    scenarios in the same order. Returns {other: {"both", "only_<target>", "only_other",
    "neither" (episode counts), "mcnemar_p" (exact, two-sided, on the discordant pairs)}}; {} if
    the target is missing. Pairing removes the scenario-to-scenario variance that the unpaired
    Wilson intervals of the success rates carry.
    """
    if target not in per_episode:
        return {}
    a = np.asarray(per_episode[target]["success"], bool).reshape(-1)
    out = {}
    for name, ep in per_episode.items():
        if name == target:
            continue
        b = np.asarray(ep["success"], bool).reshape(-1)
        if b.shape != a.shape:
            raise ValueError(f"paired outcomes need the same episodes: {target} has {a.size}, "
                             f"{name} has {b.size}")
        only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
        out[name] = {"both": int(np.sum(a & b)), f"only_{target}": only_a, "only_other": only_b,
                     "neither": int(np.sum(~a & ~b)), "mcnemar_p": mcnemar_p(only_a, only_b)}
    return out


def json_safe(x: Any) -> Any:
    """JSON-ready copy: floats with NaN/inf -> None; tuples -> lists; numpy scalars -> Python."""
    if isinstance(x, Mapping):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def results_json(results: Mapping[str, Mapping[str, Any]],
                 reference: str = "social_force") -> dict[str, Any]:
    """The benchmark result document {"planners": {name: {...}}} (JSON-ready, NaN -> None).

    Per planner: the TABLE_METRICS means, "passing" {left, right, before, after}, "ci95"
    {metric or passing_<key>: [lo, hi]}, "relative" {metric: value} (Table II), "n_episodes"
    and "guidance": the summary's "guidance" entry (`summarize_guidance`, set by the caller for
    planners that use guidance), else None.
    """
    rel = table2(results, reference)
    planners = {}
    for name, summary in results.items():
        entry = {metric: summary["mean"][metric] for metric in TABLE_METRICS}
        entry["passing"] = {key: summary["passing"][key] for key in PASSING_KEYS}
        ci = {metric: list(summary["ci95"][metric]) for metric in TABLE_METRICS}
        ci.update({f"passing_{key}": list(summary["passing_ci95"][key]) for key in PASSING_KEYS})
        entry["ci95"] = ci
        entry["relative"] = dict(rel[name]["relative"])
        entry["n_episodes"] = int(summary["n_episodes"])
        entry["guidance"] = summary.get("guidance")
        planners[name] = entry
    return json_safe({"planners": planners})


# ----------------------------------------------------------------------------- files


def atomic_write(path: str | os.PathLike, write: Callable[[Any], None], binary: bool = False):
    """Write a file atomically (shine_jax.atomic); returns the path as a string."""
    return os.fspath(atomic.write_with(path, write, binary))


def write_json(result: Mapping[str, Any], path: str | os.PathLike) -> str:
    """Write `results_json` output atomically (strict JSON: NaN written as null)."""
    text = json.dumps(json_safe(result), indent=2, allow_nan=False) + "\n"
    return atomic_write(path, lambda f: f.write(text))


def csv_rows(result: Mapping[str, Any]) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows) of the flat CSV: one row per planner."""
    columns = ["planner", "n_episodes", *TABLE_METRICS]
    columns += [f"passing_{k}" for k in PASSING_KEYS]
    ci_keys = [*TABLE_METRICS, *(f"passing_{k}" for k in PASSING_KEYS)]
    columns += [f"{k}_ci95_{side}" for k in ci_keys for side in ("lo", "hi")]
    columns += [f"relative_{k}" for k in TABLE_METRICS]
    columns += [f"guidance_{k}{suffix}" for k in GUIDANCE_KEYS
                for suffix in ("", "_ci95_lo", "_ci95_hi")]
    rows = []
    for name, entry in result["planners"].items():
        row = {"planner": name, "n_episodes": entry["n_episodes"]}
        row.update({k: entry[k] for k in TABLE_METRICS})
        row.update({f"passing_{k}": entry["passing"][k] for k in PASSING_KEYS})
        for k in ci_keys:
            lo, hi = entry["ci95"].get(k, (None, None))
            row[f"{k}_ci95_lo"], row[f"{k}_ci95_hi"] = lo, hi
        row.update({f"relative_{k}": entry["relative"].get(k) for k in TABLE_METRICS})
        guide = entry.get("guidance") or {}
        for k in GUIDANCE_KEYS:
            lo, hi = (guide.get("ci95") or {}).get(k, (None, None))
            row.update({f"guidance_{k}": guide.get(k), f"guidance_{k}_ci95_lo": lo,
                        f"guidance_{k}_ci95_hi": hi})
        rows.append({k: ("" if v is None else v) for k, v in row.items()})
    return columns, rows


def to_csv(result: Mapping[str, Any], path: str | os.PathLike) -> str:
    """Write the result as CSV (one row per planner, flat columns, empty cells for null)."""
    columns, rows = csv_rows(json_safe(result))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write(path, lambda f: f.write(buf.getvalue()))


def episodes_csv(per_episode: Mapping[str, Mapping[str, Any]],
                 path: str | os.PathLike) -> str:
    """Write one row per (planner, episode): planner, episode (index into the seeded scenario
    list), outcome (success / collision / timeout), then the other EPISODE_KEYS."""
    columns = ["planner", "episode", "outcome", *EPISODE_KEYS[3:]]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for name, ep in per_episode.items():
        ep = {k: np.asarray(v).reshape(-1) for k, v in ep.items()}
        outcome = np.where(ep["success"], "success",
                           np.where(ep["collision"], "collision", "timeout"))
        for e in range(outcome.size):
            values = [ep[k][e].item() for k in EPISODE_KEYS[3:]]
            writer.writerow([name, e, outcome[e],
                             *(f"{v:.6g}" if isinstance(v, float) else v for v in values)])
    return atomic_write(path, lambda f: f.write(buf.getvalue()))


def _fmt(x: Any, ci: Any = None) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    text = f"{x:.3f}"
    if ci is not None and all(v is not None for v in ci):
        text += f" [{ci[0]:.3f}, {ci[1]:.3f}]"
    return text


def _relative_ci(entry: Mapping[str, Any], metric: str) -> Any:
    """The 95% interval on the relative scale (the reference mean taken as exact)."""
    lo, hi = entry["ci95"].get(metric, (None, None))
    if metric in RATE_METRICS:
        return None if None in (lo, hi) else (lo, hi)
    value, rel = entry.get(metric), entry["relative"].get(metric)
    if None in (lo, hi, value, rel) or value == 0:
        return None
    return (lo * rel / value, hi * rel / value)


def markdown_tables(result: Mapping[str, Any], path: str | os.PathLike | None = None) -> str:
    """Tables II and III in markdown, the paper's values beside ours; optionally written to path.

    Ours: the relative value [95% interval] (rates absolute). Paper-only columns (DRL) and our
    planners without a paper column are shown as they are.
    """
    result = json_safe(result)
    planners = result["planners"]
    label = lambda name: PLANNER_LABELS.get(name, name)
    columns = []  # (header, values {metric: text})
    ours_by_label = {label(n): n for n in planners}
    order = list(COLUMN_ORDER) + [lab for lab in ours_by_label if lab not in COLUMN_ORDER]
    for lab in order:
        if lab in PAPER_TABLE2:
            columns.append((f"{lab} (paper)", {m: _fmt(v) for m, v in PAPER_TABLE2[lab].items()}))
        if lab in ours_by_label:
            entry = planners[ours_by_label[lab]]
            cells = {m: _fmt(entry["relative"].get(m), _relative_ci(entry, m))
                     for m in TABLE_METRICS}
            columns.append((f"{lab} (ours, n={entry['n_episodes']})", cells))
    metrics = TABLE_METRICS
    scenario = result.get("config", {}).get("scenario", "corridor")
    where = ("corridor benchmark" if scenario == "corridor"
             else f"{scenario} scenario (the paper's columns: its corridor)")
    lines = [f"Table II: {where} (rates absolute; other rows / the Social Force "
             "robot's mean; ours: value [95% CI]).", "",
             "| metric | " + " | ".join(h for h, _ in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for m in metrics:
        lines.append(f"| {METRIC_LABELS[m]} | " + " | ".join(c.get(m, "-") for _, c in columns)
                     + " |")
    lines += ["", "Table III: passing behaviour (fraction of encounters; paper: real "
              "pedestrians, ours: simulated).", "",
              "| method | left | right | before | after |", "|---|---|---|---|---|"]
    for lab in order:
        if lab in PAPER_TABLE3:
            vals = PAPER_TABLE3[lab]
            lines.append(f"| {lab} (paper) | " + " | ".join(_fmt(vals[k]) for k in PASSING_KEYS)
                         + " |")
        if lab in ours_by_label:
            entry = planners[ours_by_label[lab]]
            cells = [_fmt(entry["passing"][k], entry["ci95"].get(f"passing_{k}"))
                     for k in PASSING_KEYS]
            lines.append(f"| {lab} (ours, n={entry['n_episodes']}) | " + " | ".join(cells) + " |")
    guided = [lab for lab in order if lab in ours_by_label
              and planners[ours_by_label[lab]].get("guidance")]
    if guided:
        lines += ["", "Guidance classes in the closed loop (a replan: a control step while the "
                  "episode runs; differs: share of the replans that follow a class; [95% CI] "
                  "clustered by episode).", "",
                  "| method | " + " | ".join(GUIDANCE_LABELS[k] for k in GUIDANCE_KEYS)
                  + " | replans |", "|---|" + "---|" * (len(GUIDANCE_KEYS) + 1)]
        for lab in guided:
            guide = planners[ours_by_label[lab]]["guidance"]
            cells = [_fmt(guide[k], guide["ci95"].get(k)) for k in GUIDANCE_KEYS]
            lines.append(f"| {lab} (ours, n={guide['n_episodes']}) | " + " | ".join(cells)
                         + f" | {guide['n_replans']} |")
    paired = result.get("paired") or {}
    if paired.get("outcomes"):
        target = label(paired["target"])
        lines += ["", f"Paired success on the same scenarios ({target} against each planner; "
                  "McNemar's exact test on the episodes where only one succeeds).", "",
                  f"| against | both succeed | only {target} | only the other | neither | p |",
                  "|---|---|---|---|---|---|"]
        for name, row in paired["outcomes"].items():
            lines.append(f"| {label(name)} | {row['both']} | {row['only_' + paired['target']]}"
                         f" | {row['only_other']} | {row['neither']} | {row['mcnemar_p']:.3g} |")
    text = "\n".join(lines) + "\n"
    if path is not None:
        atomic_write(path, lambda f: f.write(text))
    return text
