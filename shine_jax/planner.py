"""The planner step: prediction, guidance, cost, selection and MPC as one pure function.

    planner = Planner(PlannerConfig(kind="shine"), params)
    state = planner.init(observation)
    command, state, info = planner.step(state, observation)     # jit/vmap/scan/export-able

The step is five pure stages, each callable on its own (figures and benchmarks use them):
predict (sanitised observation, pedestrian predictions, histories), guide (guidance candidates
and the previous class among them), score (class costs: heuristic or network), select (the class
choice: consistency factor and dwell) and solve (MPC, unguided backup, command). PlannerLike is
the interface every planner of the simulator implements.

Kinds (the closed-loop baselines of Table II share this interface):
- "lmpcc":  the MPC alone, tracking the straight line to the goal (no guidance);
- "gmpcc":  guidance + the J_len heuristic + consistency, the MPC on the selected class;
- "shine":  guidance + the SHINE network + consistency, the MPC on the selected class
            (``mpc_all_classes``: the MPC on every class in parallel, the best-ranked feasible
            class wins).
The Social Force robot lives in ``shine_sim.baselines`` with the same ``init``/``step`` signature.

Units: metres, seconds, radians. Observation arrays have P pedestrian slots with a mask; slot
identities must stay fixed across steps (the consistency factor matches classes by slot). Any
P >= 0 works (the step compiles per P): prediction, guidance, H-signatures and the network see
all P; the MPC keeps the MPCConfig.max_obstacles (12) nearest the robot at the start, padded
with masked slots when fewer (``mpc.make_problem``).
Prediction: constant velocity from the observed velocities (``prediction="observed"``, the
simulator's perfect tracks) or from a constant-velocity Kalman filter on the observed positions
(``prediction="kalman"``, noisy tracks on the robot; observed velocities are ignored).
Non-finite observations never reach the solver: a pedestrian with a non-finite position is
dropped (masked); a non-finite velocity counts as zero (the pedestrian stays an obstacle, standing
still, with prediction="observed"; "kalman" ignores velocities); a bad robot state or goal gives
the brake command with ``info.invalid_input`` set.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax import costs as costs_lib
from shine_jax import guidance, homology, mpc, network, owned, prediction
from shine_jax.errors import check_choice
from shine_jax.kinds import KINDS

BACKUP_SCHEDULES = ("cond", "parallel")  # PlannerConfig.backup_schedule
MATMUL_PRECISIONS = (None, "default", "high", "highest")  # PlannerConfig.matmul_precision
#: How the previous class is recognised among the new candidates (see PlannerConfig.class_match).
CLASS_MATCHES = ("path", "h_ref")
#: When the previous path is re-added as a candidate (see PlannerConfig.keep_previous_path).
KEEP_PREVIOUS = ("never", "dwell", "always")


@struct.dataclass
class Observation:
    """What the robot perceives at one control step.

    robot_pose (3,) [x, y, psi]; robot_velocity (2,) [v, omega] (body frame); goal (2,);
    pedestrian_positions (P, 2); pedestrian_velocities (P, 2) (used with prediction="observed");
    pedestrian_mask (P,) bool, True for tracked pedestrians; any P >= 0 (see the module
    docstring for how many the MPC constrains). pedestrian_new_track (P,) bool, optional: True
    on the first step a slot holds a (new) person, as a tracker reports a new track id there;
    the Kalman filter and the network's history start that slot afresh (None: slots never
    change hands, the simulator's exact observations).
    """

    robot_pose: jax.Array
    robot_velocity: jax.Array
    goal: jax.Array
    pedestrian_positions: jax.Array
    pedestrian_velocities: jax.Array
    pedestrian_mask: jax.Array
    pedestrian_new_track: jax.Array | None = None


@struct.dataclass
class StepInfo:
    """Diagnostics of one step (the same fields for every planner kind).

    h (P,) H_ref of the class being followed (zeros without guidance); has_class () bool;
    class_index () int32 slot among the K guidance paths (-1 without guidance); n_classes ()
    int32 valid guidance classes; guidance_status () int32 (guidance.STATUS_*, -1 without
    guidance); mpc_feasible () bool; fallback () bool no feasible plan (the command is then
    MPCConfig.on_failure's); invalid_input () bool; objective () MPC objective; plan (N+1, 2)
    the MPC's planned positions; reference (N+1, 2) the path the MPC tracked; guidance_paths
    (K, N+1, 2) and guidance_valid (K,) (K = 1 and all invalid without guidance); class_costs
    (K,) selection costs (inf where invalid);
    class_changed () bool: a class is followed, the previous one was known, and they differ;
    class_lengths (K,) J_len of each candidate (GuidanceResult.length, m; inf where invalid; (1,)
    inf without guidance): J_len's choice, without the consistency factor or the dwell, is its
    argmin.
    """

    h: jax.Array
    has_class: jax.Array
    class_index: jax.Array
    n_classes: jax.Array
    guidance_status: jax.Array
    mpc_feasible: jax.Array
    fallback: jax.Array
    invalid_input: jax.Array
    objective: jax.Array
    plan: jax.Array
    reference: jax.Array
    guidance_paths: jax.Array
    guidance_valid: jax.Array
    class_costs: jax.Array
    class_changed: jax.Array
    class_lengths: jax.Array


@runtime_checkable
class PlannerLike(Protocol):
    """What the simulator needs of a planner (Planner, shine_sim.baselines.SocialForceRobot).

    init(observation, key=None) -> state: a pytree, for a robot that has just started observing
    (key: its PRNG key, where the planner is random); step(state, observation) -> (command (2,)
    [v m/s, omega rad/s], next state, StepInfo). Both pure and traceable (jit, vmap, lax.scan);
    shine_sim.env treats the planner object as static.
    """

    def init(self, observation: Observation, key: jax.Array | None = None) -> Any: ...

    def step(self, state: Any, observation: Observation
             ) -> tuple[jax.Array, Any, StepInfo]: ...


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Static planner settings; SHINE's closed-loop defaults (docs/reference.md).

    The planner owns the quantities its stages share and fills them into its sections
    (shine_jax.owned; OWNED lists where each goes): the horizon (horizon_steps N, dt s), the
    speed and acceleration limits (v_max m/s, a_max m/s^2), the bodies (robot_radius m: one
    disc covering the robot; pedestrian_radius m: a pedestrian's body) and the allowance
    pedestrian_margin (m) for perception and tracking error (the guidance and the MPC keep
    robot_radius + planning_radius between centres; docs/config.md derives each number), the
    network's history (history_steps, and its
    spacing history_stride x control_period s) and the control period (s, the Kalman filter's
    step and the MPC's command timing). Set them here; a section built with a different value
    is adopted while the planner's field is at its default, and a contradiction is one
    ValueError.

    kind: one of KINDS. heuristic: the gmpcc cost ("length" = J_len, "acceleration", "mix").
    consistency: the previous class's cost is divided by it. Guidance goals: a grid of
    goal_grid = (longitudinal, lateral) points spaced over +-goal_spread = (along, across) m
    around a sub-goal on the line to the goal, at most subgoal_fraction x v_max x T ahead (the
    goal itself when nearer); goal cost = distance to the sub-goal. The network
    reads history_steps positions every history_stride control periods (8 x 0.05 s = 0.4 s, its
    training dt) and neighbours within neighbour_range m.

    class_match: how the class followed at the last replan is found among the new candidates, for
    the consistency factor and StepInfo.class_changed. "path" (default): a candidate continues it
    when it passes every pedestrian as the previous guidance path does, shifted by the elapsed time
    (homology.relative_h == 0); this follows the physical passing sides as the robot moves. "h_ref":
    equal H_ref (the reference's rule, docs/reference.md, 'Heuristic costs and selection'); H_ref is
    relative to the straight line from the robot's current position, which moves with the robot, so
    the same label can name the other physical side a few replans later (in the head-on switch the
    label stays 0 while the robot changes side). previous_max_age: control periods a previous path
    stays comparable while no class is found. keep_previous_path: when to re-add that path as a
    candidate if sampling missed its class (see previous_class). "never" (default); "always":
    whenever it is missed, which can hold on to closing gaps (BENCHMARKS.md has the corridor
    collision rates); "dwell" only within min_dwell_steps of a class change, so that the dwell
    holds a fresh class even on replans whose samples miss it (True / False: "always" / "never").
    min_dwell_steps: for this many control periods after a class change, the new class is kept
    whenever a candidate continues it (0: the consistency factor alone, as in the reference). The
    learned cost can differ by orders of magnitude between classes and its H_ref input relabels a
    physical class when the straight line sweeps over a pedestrian, so without a dwell the followed
    class can flip back and forth within a few replans (the gentle head-on switch, switch_y=-4);
    0.5 s is shorter than a human side change.
    """

    kind: str = "shine"
    horizon_steps: int = 30
    dt: float = 0.2
    v_max: float = 1.5
    a_max: float = 2.0
    robot_radius: float = 0.325
    control_period: float = 0.05
    guidance: guidance.GuidanceConfig = guidance.GuidanceConfig()
    mpc: mpc.MPCConfig = mpc.MPCConfig()
    network: network.NetworkConfig = network.NetworkConfig()
    kalman: prediction.KalmanConfig = prediction.KalmanConfig()
    prediction: str = "observed"  #: "observed" | "kalman"
    heuristic: str = "length"
    consistency: float = 1.33
    mpc_all_classes: bool = False
    goal_grid: tuple[int, int] = (3, 5)
    goal_spread: tuple[float, float] = (1.0, 2.0)
    subgoal_fraction: float = 0.8
    pedestrian_radius: float = 0.2
    pedestrian_margin: float = 0.1
    history_steps: int = 8
    history_stride: int = 8
    neighbour_range: float = 10.0
    class_match: str = "path"
    previous_max_age: int = 20
    keep_previous_path: str = "never"
    min_dwell_steps: int = 10
    #: When the guided MPC fails, also solve the unguided one (LMPCC's straight-line warm
    #: start) and follow it if it succeeds, instead of braking (T-MPC++'s non-guided planner).
    #: A lax.cond: one robot pays the second solve only at failures (under vmap: every step).
    #: It replaces brake steps by driving on where the guided problem is infeasible
    #: (BENCHMARKS.md has the corridor's brake steps with and without it).
    unguided_backup: bool = True
    #: How the backup runs. "cond": only where the guided solve failed (a lax.cond; under vmap
    #: it becomes a select, so a batch pays both solves one after the other). "parallel": the
    #: guided and the unguided problem as one vmapped solve of two: the same results and twice
    #: the work for one robot, but half the sequential depth for a batch on a GPU.
    backup_schedule: str = "cond"
    #: Matmul precision inside the step (jax.default_matmul_precision while tracing it):
    #: "highest" keeps float32 matmuls (guidance interpolation, the network) on GPUs, whose
    #: default is TF32 (a 10-bit mantissa: about 2 cm at 40 m), so a GPU plans as the CPU does;
    #: None leaves the platform default. No effect on CPUs.
    matmul_precision: str | None = "highest"

    #: Owned field -> the section fields it fills (one source per quantity).
    OWNED = {
        "horizon_steps": ("guidance.horizon_steps", "mpc.horizon_steps"),
        "dt": ("guidance.dt", "mpc.dt"),
        "v_max": ("guidance.max_velocity", "mpc.v_max"),
        "a_max": ("guidance.max_acceleration", "mpc.a_max"),
        "robot_radius": ("guidance.robot_radius", "mpc.robot_radius"),
        "history_steps": ("network.history_steps",),
        "control_period": ("mpc.control_period",),
    }

    def __post_init__(self):
        owned.fill(self, self.OWNED, extra={
            "network.dt": round(self.history_stride * self.control_period, 12),
            "mpc.pedestrian_radius": self.planning_radius})
        if isinstance(self.keep_previous_path, bool):
            object.__setattr__(self, "keep_previous_path",
                               "always" if self.keep_previous_path else "never")
        for value, valid, name in (
                (self.keep_previous_path, KEEP_PREVIOUS, "keep_previous_path"),
                (self.kind, KINDS, "planner kind"),
                (self.prediction, ("observed", "kalman"), "prediction"),
                (self.class_match, CLASS_MATCHES, "class_match"),
                (self.backup_schedule, BACKUP_SCHEDULES, "backup_schedule"),
                (self.matmul_precision, MATMUL_PRECISIONS, "matmul_precision"),
                (self.heuristic, costs_lib.HEURISTICS, "heuristic")):
            check_choice(value, valid, name=name)

    @property
    def planning_radius(self) -> float:
        """m, the radius the guidance and the MPC keep around every pedestrian (plus the robot
        radius): the body and the allowance for perception and tracking error."""
        return round(self.pedestrian_radius + self.pedestrian_margin, 12)

    @property
    def buffer_length(self) -> int:
        """Control periods kept in the history buffer (1 + (H - 1) x stride)."""
        return 1 + (self.history_steps - 1) * self.history_stride


@struct.dataclass
class PlannerState:
    """Everything the step carries between calls (a pytree; shapes fixed by P, N and K).

    key: PRNG key for the guidance samples; steps () int32 calls so far; controls (N, 2) the last
    MPC solution [a, omega] (warm start), controls_valid () bool; previous_h (P,), previous_path
    (N+1, 2) and previous_valid () bool: H_ref and guidance path of the class followed last,
    stored previous_age () int32 control periods ago, and followed since dwell () int32 control
    periods (since the last class change); robot_buffer (L, 2), robot_present (L,),
    pedestrian_buffer (P, L, 2), pedestrian_present (P, L): world positions of the last L control
    periods, oldest first; kalman: the pedestrian tracks.
    """

    key: jax.Array
    steps: jax.Array
    controls: jax.Array
    controls_valid: jax.Array
    previous_h: jax.Array
    previous_path: jax.Array
    previous_age: jax.Array
    previous_valid: jax.Array
    dwell: jax.Array
    robot_buffer: jax.Array
    robot_present: jax.Array
    pedestrian_buffer: jax.Array
    pedestrian_present: jax.Array
    kalman: prediction.KalmanState


def check_observation(observation: Observation, state: PlannerState | None = None) -> int:
    """Check the observation's shapes (static, at trace time) and, given a state, that it was
    made for the same pedestrian count; returns P. Raises a one-line ValueError."""
    o = observation
    shape = lambda a: tuple(jnp.shape(a))
    pos = shape(o.pedestrian_positions)
    if len(pos) != 2 or pos[1] != 2:
        raise ValueError(f"Observation.pedestrian_positions must have shape (P, 2), got {pos}")
    p = pos[0]
    for name, want in (("robot_pose", (3,)), ("robot_velocity", (2,)), ("goal", (2,)),
                       ("pedestrian_velocities", (p, 2)), ("pedestrian_mask", (p,)),
                       ("pedestrian_new_track", (p,))):
        if name == "pedestrian_new_track" and o.pedestrian_new_track is None:
            continue
        if shape(getattr(o, name)) != want:
            raise ValueError(f"Observation.{name} must have shape {want} (P = {p}), got "
                             f"{shape(getattr(o, name))}")
    if state is not None and shape(state.previous_h) != (p,):
        raise ValueError(f"the planner state was made for {shape(state.previous_h)[0]} "
                         f"pedestrians, the observation has P = {p}: call init again")
    return p


def _finite(x: jax.Array) -> jax.Array:
    return jnp.all(jnp.isfinite(x))


def _roll_in(buffer: jax.Array, value: jax.Array, axis: int) -> jax.Array:
    """Drop the oldest entry along axis and append value at the end."""
    rolled = jnp.roll(buffer, -1, axis=axis)
    index = [slice(None)] * buffer.ndim
    index[axis] = -1
    return rolled.at[tuple(index)].set(value)


def goal_grid(position: jax.Array, goal: jax.Array, config: PlannerConfig
              ) -> tuple[jax.Array, jax.Array]:
    """Guidance goals (G, 2) around a reachable sub-goal toward goal, and their costs (G,)."""
    g = config.guidance
    reach = config.subgoal_fraction * g.max_velocity * g.horizon_steps * g.dt
    d = goal - position
    dist = jnp.sqrt(jnp.sum(d * d) + 1e-12)
    direction = jnp.where(dist > 1e-6, d / dist, jnp.array([1.0, 0.0], d.dtype))
    normal = jnp.stack([-direction[1], direction[0]])
    n_along, n_across = config.goal_grid
    along = jnp.linspace(-config.goal_spread[0], config.goal_spread[0], n_along) \
        if n_along > 1 else jnp.zeros(1)
    across = jnp.linspace(-config.goal_spread[1], config.goal_spread[1], n_across) \
        if n_across > 1 else jnp.zeros(1)
    centre_dist = jnp.minimum(dist, reach)
    a = jnp.clip(centre_dist + along, 0.0, reach + config.goal_spread[0])
    # Nothing beyond the final goal: the along offsets only pull back there.
    a = jnp.where(dist <= reach, jnp.minimum(a, dist), a)
    pts = (position + a[:, None, None] * direction + across[None, :, None] * normal)
    pts = pts.reshape(-1, 2)
    subgoal = position + centre_dist * direction
    costs = jnp.sqrt(jnp.sum((pts - subgoal) ** 2, -1) + 1e-12)
    return pts, costs


def _agent_frame(points: jax.Array, origin: jax.Array, heading: jax.Array) -> jax.Array:
    c, s = jnp.cos(heading), jnp.sin(heading)
    d = points - origin
    return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


# --- the stages of one step -----------------------------------------------------------------------


@struct.dataclass
class Prediction:
    """What the step knows of the world: the sanitised observation, the pedestrian predictions
    and the histories the network reads (the output of ``predict``).

    robot_ok () bool: the robot pose, velocity and goal are finite; pose (3,), velocity (2,)
    [v, omega], goal (2,): the observation's (zeros, and the goal at the position, where not
    robot_ok); measured_speed () m/s the observed v where finite, else 0 (the brake's start).
    pedestrians (P, 2) m observed positions (0 where not seen); seen (P,) bool
    tracked with a finite position. obstacles (P, N+1, 2) m predicted positions at t_k = k dt
    (0 where masked); mask (P,) bool the predicted pedestrians; radii (P,) m
    (PlannerConfig.planning_radius). robot_buffer (L, 2), robot_present (L,),
    pedestrian_buffer (P, L, 2), pedestrian_present (P, L): the histories with this step
    appended; kalman: the updated tracks.
    """

    robot_ok: jax.Array
    pose: jax.Array
    velocity: jax.Array
    measured_speed: jax.Array
    goal: jax.Array
    pedestrians: jax.Array
    seen: jax.Array
    obstacles: jax.Array
    mask: jax.Array
    radii: jax.Array
    robot_buffer: jax.Array
    robot_present: jax.Array
    pedestrian_buffer: jax.Array
    pedestrian_present: jax.Array
    kalman: prediction.KalmanState

    @property
    def start_velocity(self) -> jax.Array:
        """The robot's world velocity (2,) m/s: v along the heading."""
        return self.velocity[0] * jnp.stack([jnp.cos(self.pose[2]), jnp.sin(self.pose[2])])

    @property
    def mpc_state(self) -> jax.Array:
        """The MPC's state (4,) [x, y, psi, v]."""
        return jnp.stack([self.pose[0], self.pose[1], self.pose[2], self.velocity[0]])


@struct.dataclass
class Guidance:
    """Guidance candidates of one step (the output of ``guide``).

    result: the guidance.GuidanceResult (K paths), with the previous path re-added when
    PlannerConfig.keep_previous_path says so; continues (K,) bool the valid candidates in the
    class followed at the last replan; known () bool a class was followed within
    previous_max_age control periods.
    """

    result: guidance.GuidanceResult
    continues: jax.Array
    known: jax.Array


@struct.dataclass
class Selection:
    """The class choice of one step (the output of ``select``): index () int32 the candidate
    to follow (0 when none), has_class () bool; same () bool it continues the previous class
    and the last MPC solution is valid (the MPC warm-starts from it)."""

    index: jax.Array
    has_class: jax.Array
    same: jax.Array


@struct.dataclass
class Solution:
    """The MPC result of one step (the output of ``solve``).

    mpc: the mpc.Solution followed (guided, or the unguided backup's where it rescued a failed
    solve); index () int32 the class followed (with mpc_all_classes the best-ranked feasible
    one; -1 without guidance); reference (N+1, 2) m the path the MPC tracked; command (2,)
    [v, omega] (the brake command for a bad robot state or a non-finite solution); fallback ()
    bool no feasible plan or a bad robot state.
    """

    mpc: mpc.Solution
    index: jax.Array
    reference: jax.Array
    command: jax.Array
    fallback: jax.Array


def predict(config: PlannerConfig, state: PlannerState, observation: Observation) -> Prediction:
    """Stage 1: sanitise the observation (non-finite pedestrians dropped, non-finite velocities
    zeroed), predict the pedestrians over the horizon (PlannerConfig.prediction) and append this
    step to the histories. Shapes as in Prediction."""
    mcfg = config.mpc
    n = mcfg.horizon_steps
    obs = observation
    robot_ok = (_finite(obs.robot_pose) & _finite(obs.robot_velocity) & _finite(obs.goal))
    pose = jnp.where(robot_ok, obs.robot_pose, 0.0)
    velocity = jnp.where(robot_ok, obs.robot_velocity, 0.0)
    goal = jnp.where(robot_ok, obs.goal, pose[:2])
    ped_ok = obs.pedestrian_mask & jnp.all(jnp.isfinite(obs.pedestrian_positions), -1)
    ped_pos = jnp.where(ped_ok[:, None], obs.pedestrian_positions, 0.0)

    new_track = obs.pedestrian_new_track
    kalman, _ = prediction.kalman_step(state.kalman, obs.pedestrian_positions, ped_ok,
                                       dt=mcfg.control_period, config=config.kalman,
                                       new_track=new_track)
    # A slot that now holds someone else forgets the previous person's history.
    old_present = (state.pedestrian_present if new_track is None
                   else state.pedestrian_present & ~jnp.asarray(new_track, bool)[:, None])
    if config.prediction == "kalman":
        pred, ped_mask = prediction.kalman_predict(kalman, n, mcfg.dt)
        ped_mask = ped_mask & obs.pedestrian_mask
    else:
        vel_ok = ped_ok & jnp.all(jnp.isfinite(obs.pedestrian_velocities), -1)
        ped_vel = jnp.where(vel_ok[:, None], obs.pedestrian_velocities, 0.0)
        pred = prediction.constant_velocity(ped_pos, ped_vel, steps=n, dt=mcfg.dt)
        ped_mask = ped_ok
    pred = jnp.where(ped_mask[:, None, None], pred, 0.0)
    return Prediction(
        robot_ok=robot_ok, pose=pose, velocity=velocity,
        measured_speed=jnp.where(jnp.isfinite(obs.robot_velocity[0]), obs.robot_velocity[0], 0.0),
        goal=goal, pedestrians=ped_pos,
        seen=ped_ok, obstacles=pred, mask=ped_mask,
        radii=jnp.full(ped_mask.shape, config.planning_radius, pred.dtype),
        # Histories (for the network), one entry per control period.
        robot_buffer=_roll_in(state.robot_buffer, pose[:2], 0),
        robot_present=_roll_in(state.robot_present, robot_ok, 0),
        pedestrian_buffer=_roll_in(state.pedestrian_buffer, ped_pos, 1),
        pedestrian_present=_roll_in(old_present, ped_ok, 1), kalman=kalman)


def guide(config: PlannerConfig, state: PlannerState, predicted: Prediction, *,
          key: jax.Array) -> Guidance:
    """Stage 2: guidance candidates toward the goal grid (guidance.plan with the PRNG key), and
    which of them continue the class followed at the last replan (previous_class)."""
    position, start_velocity = predicted.pose[:2], predicted.start_velocity
    goals, goal_costs = goal_grid(position, predicted.goal, config)
    g = guidance.plan(key, start=position, start_velocity=start_velocity, goals=goals,
                      goal_costs=goal_costs, obstacles=predicted.obstacles,
                      obstacle_radii=predicted.radii, config=config.guidance,
                      obstacle_mask=predicted.mask)
    g, continues, known = previous_class(config, state, g, predicted=predicted)
    return Guidance(result=g, continues=continues, known=known)


def previous_class(config: PlannerConfig, state: PlannerState, g: guidance.GuidanceResult, *,
                   predicted: Prediction) -> tuple[guidance.GuidanceResult, jax.Array, jax.Array]:
    """Finds the class followed at the last replan among the candidates g (K paths).

    Returns (g, continues (K,) bool, known () bool): known when a class was followed within
    previous_max_age control periods; continues marks the valid candidates in it. With
    class_match="path", when sampling missed that class but the previous path, shifted by the
    elapsed time and re-anchored at the robot, is still collision-free, it is added as a
    candidate (guidance.with_path, per keep_previous_path) so the consistency factor can keep it.
    """
    cfg = config
    pred, ped_mask = predicted.obstacles, predicted.mask
    age = state.previous_age + 1
    known = state.previous_valid & (age <= cfg.previous_max_age)
    if cfg.class_match == "h_ref":
        hit = homology.same_class(g.h, state.previous_h[None], ped_mask[None])
        return g, hit & g.valid & known, known
    n = cfg.mpc.horizon_steps
    before = homology.shift_path(state.previous_path, age * cfg.mpc.control_period,
                                 cfg.guidance.dt)
    fade = (1.0 - jnp.arange(n + 1, dtype=before.dtype) / n)[:, None]
    before = before + fade * (predicted.pose[:2] - before[0])
    rel = homology.relative_h(g.paths, before[None], pred[None])  # (K, P)
    hit = jnp.all((rel == 0) | ~ped_mask[None], axis=-1) & g.valid & known
    if cfg.keep_previous_path == "never":
        return g, hit, known
    keep = (known & ~jnp.any(hit)
            & guidance.path_clear(before, pred, predicted.radii, config=cfg.guidance,
                                  obstacle_mask=ped_mask))
    if cfg.keep_previous_path == "dwell":
        keep = keep & (state.dwell < cfg.min_dwell_steps)
    h = homology.h_signature(before, pred) * ped_mask
    g, slot = guidance.with_path(g, before, h, start_velocity=predicted.start_velocity,
                                 config=cfg.guidance, insert=keep)
    hit = jnp.where(keep, jnp.arange(hit.shape[0]) == slot, hit)
    return g, hit, known


def score(config: PlannerConfig, g: guidance.GuidanceResult, predicted: Prediction, *,
          params: Any = None) -> jax.Array:
    """Stage 3: the class costs (K,) of the candidates, lower is better: the heuristic
    (PlannerConfig.heuristic) for gmpcc, the SHINE network (params) on the agent-frame
    histories for shine (network.INVALID_COST where invalid). The consistency factor is applied
    by ``select``."""
    cfg = config
    if cfg.kind == "gmpcc":
        return costs_lib.heuristic(cfg.heuristic, g.length, g.acceleration)
    pose = predicted.pose
    idx = jnp.arange(cfg.history_steps) * cfg.history_stride
    r_hist = _agent_frame(predicted.robot_buffer[idx], pose[:2], pose[2])
    p_hist = _agent_frame(predicted.pedestrian_buffer[:, idx], pose[:2], pose[2])
    near = jnp.sqrt(jnp.sum(p_hist[:, -1] ** 2, -1)) < cfg.neighbour_range
    p_present = predicted.pedestrian_present[:, idx] & (near & predicted.mask)[:, None]
    feats = network.featurize(r_hist, predicted.robot_present[idx], neighbour_positions=p_hist,
                              neighbour_present=p_present, h=g.h, candidate_mask=g.valid,
                              dt=cfg.history_stride * cfg.mpc.control_period)
    out = network.cost(params, feats, cfg.network)
    return jnp.where(g.valid, out, network.INVALID_COST)


def select(config: PlannerConfig, state: PlannerState, guided: Guidance, *,
           class_costs: jax.Array, consistency: jax.Array | None = None) -> Selection:
    """Stage 4: the class to follow: the least class cost (K,), the previous class's cost divided
    by the consistency factor (costs.select_favouring; consistency: an array in place of
    config.consistency); within min_dwell_steps of a class change only candidates that continue
    the class are eligible when any does (the dwell)."""
    continues = guided.continues
    hold = jnp.any(continues) & (state.dwell < config.min_dwell_steps)
    index, has_class = costs_lib.select_favouring(
        class_costs, jnp.where(hold, continues, guided.result.valid), continues,
        consistency=config.consistency if consistency is None else consistency)
    return Selection(index=index, has_class=has_class,
                     same=has_class & continues[index] & state.controls_valid)


def mpc_problem(config: PlannerConfig, predicted: Prediction, *,
                weights: mpc.CostWeights | None = None) -> mpc.Problem:
    """The step's MPC problem (straight reference to the goal, the predicted pedestrians as
    obstacles; mpc.make_problem) before a guidance path replaces the reference; weights: the
    cost weights as arrays (None: config.mpc's)."""
    return mpc.make_problem(predicted.mpc_state, predicted.goal, predicted.obstacles,
                            config=config.mpc, radii=predicted.radii, mask=predicted.mask,
                            weights=weights)


def solve(config: PlannerConfig, state: PlannerState, predicted: Prediction, *,
          guided: Guidance | None = None, selection: Selection | None = None,
          class_costs: jax.Array | None = None,
          weights: mpc.CostWeights | None = None) -> Solution:
    """Stage 5: the MPC on the selected class's path (the straight line without guidance, as
    lmpcc; with mpc_all_classes on every class), the unguided backup where configured, and the
    command: the brake for a bad robot state or a non-finite solution. guided, selection and
    class_costs: the outputs of guide, select and score (None: no guidance); weights: the MPC's
    cost weights as arrays (None: config.mpc's)."""
    cfg = config
    mcfg = cfg.mpc
    mpc_state = predicted.mpc_state
    problem = mpc_problem(cfg, predicted, weights=weights)
    warm = jnp.where(state.controls_valid, mpc.shift(state.controls, mcfg), 0.0)
    if guided is None:
        reference = problem.reference
        init = jnp.where(state.controls_valid, warm,
                         mpc.warm_start_from_path(mpc_state, reference, mcfg))
        sol = mpc.solve(problem, mcfg, init)
        index = jnp.full((), -1, jnp.int32)
    else:
        g, index, has_class, same = (guided.result, selection.index, selection.has_class,
                                     selection.same)
        parallel_backup = cfg.unguided_backup and cfg.backup_schedule == "parallel"
        reference = jnp.where(has_class, g.paths[index], problem.reference)
        init = jnp.where(same, warm, mpc.warm_start_from_path(mpc_state, reference, mcfg))
        if cfg.mpc_all_classes:
            sol, index = _solve_all(mcfg, problem, g, class_costs, index, has_class, warm, same)
            reference = jnp.where(has_class, g.paths[index], problem.reference)
            parallel_backup = False
        elif parallel_backup:
            sol = _solve_beside_backup(mcfg, problem, reference, init, mpc_state, warm,
                                       state.controls_valid)
        else:
            sol = mpc.solve(problem.replace(reference=reference), mcfg, init)
        if cfg.unguided_backup and not parallel_backup:
            sol = _with_backup(mcfg, sol, problem, mpc_state, warm, state.controls_valid)

    # Bad robot state: brake from the measured speed when that is finite, else stop.
    robot_ok = predicted.robot_ok
    brake = mpc.brake_command(mpc_state.at[3].set(jnp.where(robot_ok, predicted.velocity[0],
                                                            predicted.measured_speed)), mcfg)
    command = jnp.where(robot_ok, sol.command, brake)
    command = jnp.where(jnp.all(jnp.isfinite(command)), command, brake)
    return Solution(mpc=sol, index=index, reference=reference, command=command,
                    fallback=sol.fallback | ~robot_ok)


def initial_state(config: PlannerConfig, observation: Observation, *,
                  key: jax.Array | None = None) -> PlannerState:
    """Initial state for a robot that has just started observing: empty histories, no previous
    class, no warm start; key: the guidance's PRNG key (None: PRNGKey(0))."""
    cfg = config
    p = check_observation(observation)
    n, ln = cfg.mpc.horizon_steps, cfg.buffer_length
    dtype = observation.robot_pose.dtype
    key = jax.random.PRNGKey(0) if key is None else key
    return PlannerState(
        key=key, steps=jnp.zeros((), jnp.int32), controls=jnp.zeros((n, 2), dtype),
        controls_valid=jnp.zeros((), bool), previous_h=jnp.zeros((p,), dtype),
        previous_path=jnp.zeros((n + 1, 2), dtype), previous_age=jnp.zeros((), jnp.int32),
        previous_valid=jnp.zeros((), bool),
        dwell=jnp.full((), cfg.min_dwell_steps, jnp.int32),
        robot_buffer=jnp.zeros((ln, 2), dtype),
        robot_present=jnp.zeros((ln,), bool), pedestrian_buffer=jnp.zeros((p, ln, 2), dtype),
        pedestrian_present=jnp.zeros((p, ln), bool),
        kalman=prediction.KalmanState.empty(p))


def _backup_init(config: mpc.MPCConfig, problem, mpc_state, warm, warm_valid):
    """The backup's initial controls: the warm start, else the straight line's."""
    return jnp.where(warm_valid, warm, mpc.warm_start_from_path(mpc_state, problem.reference,
                                                                config))


def _rescued(sol, backup):
    """sol where it is feasible, else backup where that is, else sol."""
    use = ~sol.feasible & backup.feasible
    return jax.tree.map(lambda b, a: jnp.where(use, b, a), backup, sol)


def _unguided(problem):
    """The backup's problem: the straight reference, no half-planes (T-MPC++'s non-guided
    planner)."""
    return problem.replace(plane_mask=jnp.zeros(problem.obstacle_mask.shape, bool))


def _with_backup(config: mpc.MPCConfig, sol, problem, mpc_state, warm, warm_valid):
    """sol, or the unguided MPC's solution where sol failed and the unguided one did not."""
    def rescue(sol):
        init = _backup_init(config, problem, mpc_state, warm, warm_valid)
        return _rescued(sol, mpc.solve(_unguided(problem), config, init))

    return jax.lax.cond(sol.feasible, lambda s: s, rescue, sol)


def _solve_beside_backup(config: mpc.MPCConfig, problem, reference, init, mpc_state, warm,
                         warm_valid):
    """The guided solve and the unguided backup as one vmapped solve of two problems."""
    refs = jnp.stack([reference, problem.reference])
    inits = jnp.stack([init, _backup_init(config, problem, mpc_state, warm, warm_valid)])
    planes = jnp.stack([jnp.ones_like(problem.obstacle_mask), jnp.zeros_like(
        problem.obstacle_mask)])  # the guided solve keeps its half-planes, the backup none
    both = jax.vmap(lambda r, u, m: mpc.solve(problem.replace(reference=r, plane_mask=m),
                                              config, u))(refs, inits, planes)
    return _rescued(jax.tree.map(lambda x: x[0], both), jax.tree.map(lambda x: x[1], both))


def _solve_all(config: mpc.MPCConfig, problem, g, class_costs, index, has_class, warm, same):
    """MPC on every class in parallel; the best-ranked feasible class wins."""
    k = g.valid.shape[0]
    inits = jax.vmap(lambda p: mpc.warm_start_from_path(problem.state, p, config))(g.paths)
    inits = jnp.where((same & (jnp.arange(k) == index))[:, None, None], warm, inits)
    sols = jax.vmap(lambda ref, u: mpc.solve(problem.replace(reference=ref), config, u,
                                             multi_start=False))(g.paths, inits)
    # Rank: the selection cost, with the selected (consistency-adjusted) class first.
    rank = jnp.where(jnp.arange(k) == index, -jnp.inf, class_costs)
    eligible = g.valid & sols.feasible
    pick = jnp.argmin(jnp.where(eligible, rank, jnp.inf))
    pick = jnp.where(jnp.any(eligible), pick, index)
    best = jax.tree_util.tree_map(lambda a: a[pick], sols)
    return best, jnp.where(has_class, pick, index)


@struct.dataclass
class Tunable:
    """Planner quantities as arrays, so that a step can be differentiated (or vmapped) with
    respect to them; a None field keeps the config's value. mpc_weights: the MPC's cost weights
    (mpc.CostWeights); consistency (): the consistency factor (it only enters the class
    choice, an argmin: its pathwise derivative is zero)."""

    mpc_weights: mpc.CostWeights | None = None
    consistency: jax.Array | None = None


class Planner:
    """A planner of one kind with its network parameters (None for lmpcc and gmpcc).

    `init` and `step` are pure functions of arrays (the config and parameters are closed over),
    so `jax.jit(planner.step)`, vmap over scenes and lax.scan over an episode all work, and
    `shine_jax.runtime` exports the step with the weights included. The step is the composition
    of the module's stages predict, guide, score, select and solve (lmpcc: predict and solve).
    tunable: arrays that replace config values (``Tunable``; they may be tracers, e.g. inside
    jax.grad).

    Derivatives: the command is differentiable with respect to the observation and the tunable
    arrays through prediction and the MPC (``mpc.implicit``); guidance, scoring and the class
    choice are discrete decisions and pass no gradient (their inputs are stop_gradient).
    """

    def __init__(self, config: PlannerConfig = PlannerConfig(), params: Any = None, *,
                 tunable: Tunable | None = None):
        if config.kind == "shine" and params is None:
            raise ValueError("the shine planner needs network parameters "
                             "(shine_jax.checkpoint.load_shipped('all'))")
        self.config = config
        self.params = params
        self.tunable = Tunable() if tunable is None else tunable

    # -- state ------------------------------------------------------------------------------------
    def init(self, observation: Observation, key: jax.Array | None = None) -> PlannerState:
        """Initial state for a robot that has just started observing (initial_state)."""
        return initial_state(self.config, observation, key=key)

    # -- one control step --------------------------------------------------------------------------
    def step(self, state: PlannerState, observation: Observation
             ) -> tuple[jax.Array, PlannerState, StepInfo]:
        """One control period: returns (command (2,) [v, omega], next state, StepInfo).

        Any P >= 0 pedestrians (state from ``init`` with the same P); wrong shapes raise a
        one-line ValueError."""
        check_observation(observation, state)
        precision = self.config.matmul_precision
        if precision is None:
            return self._step(state, observation)
        with jax.default_matmul_precision(precision):
            return self._step(state, observation)

    def _step(self, state: PlannerState, observation: Observation
              ) -> tuple[jax.Array, PlannerState, StepInfo]:
        cfg = self.config
        n = cfg.mpc.horizon_steps
        predicted = predict(cfg, state, observation)
        key, k_plan = jax.random.split(state.key)
        dtype = predicted.obstacles.dtype
        tune = self.tunable
        if cfg.kind == "lmpcc":
            solution = solve(cfg, state, predicted, weights=tune.mpc_weights)
            paths = jnp.zeros((1, n + 1, 2), dtype)
            g_valid = jnp.zeros((1,), bool)
            class_costs = class_lengths = jnp.full((1,), jnp.inf, dtype)
            h = jnp.zeros_like(state.previous_h)
            has_class = jnp.zeros((), bool)
            index = jnp.full((), -1, jnp.int32)
            n_classes = jnp.zeros((), jnp.int32)
            status = jnp.full((), -1, jnp.int32)
            followed_path = solution.reference
            changed = jnp.zeros((), bool)
        else:
            discrete = jax.lax.stop_gradient(predicted)  # guidance and choice: no gradient
            # ... from the carried state either (its previous path, class and dwell): under
            # forward mode a scan's carry holds dense tangents, which would otherwise be pushed
            # through every guidance operation (wasted work, and 0 * inf where one is singular)
            guided = guide(cfg, jax.lax.stop_gradient(state), discrete, key=k_plan)
            g = guided.result
            class_costs = score(cfg, g, discrete, params=jax.lax.stop_gradient(self.params))
            chosen = select(cfg, state, guided, class_costs=class_costs,
                            consistency=tune.consistency)
            solution = solve(cfg, state, predicted, guided=guided, selection=chosen,
                             class_costs=class_costs, weights=tune.mpc_weights)
            has_class, index = chosen.has_class, solution.index
            followed_path = g.paths[index]
            changed = has_class & guided.known & ~guided.continues[index]
            h = jnp.where(has_class, g.h[index], 0.0)
            paths, g_valid = g.paths, g.valid
            class_costs = jnp.where(g.valid, class_costs, jnp.inf)
            class_lengths = jnp.where(g.valid, g.length, jnp.inf).astype(dtype)
            n_classes = g.n_valid.astype(jnp.int32)
            status = g.status.astype(jnp.int32)
            index = jnp.where(has_class, index, -1).astype(jnp.int32)

        sol, robot_ok = solution.mpc, predicted.robot_ok
        new_state = PlannerState(
            key=key, steps=state.steps + 1, controls=jnp.where(sol.feasible, sol.controls, 0.0),
            controls_valid=sol.feasible & robot_ok,
            previous_h=jnp.where(has_class, h, state.previous_h),
            previous_path=jnp.where(has_class, followed_path, state.previous_path),
            previous_age=jnp.where(has_class, 0, jnp.minimum(state.previous_age + 1,
                                                             cfg.previous_max_age + 1)),
            previous_valid=(has_class | state.previous_valid) & robot_ok,
            dwell=jnp.where(changed, 0, jnp.minimum(state.dwell + 1, cfg.min_dwell_steps)),
            robot_buffer=predicted.robot_buffer, robot_present=predicted.robot_present,
            pedestrian_buffer=predicted.pedestrian_buffer,
            pedestrian_present=predicted.pedestrian_present, kalman=predicted.kalman)
        info = StepInfo(
            h=h, has_class=has_class, class_index=index, n_classes=n_classes,
            guidance_status=status, mpc_feasible=sol.feasible, fallback=solution.fallback,
            invalid_input=~robot_ok, objective=sol.objective, plan=sol.states[:, :2],
            reference=solution.reference, guidance_paths=paths, guidance_valid=g_valid,
            class_costs=class_costs, class_changed=changed & robot_ok,
            class_lengths=class_lengths)
        return solution.command, new_state, info
