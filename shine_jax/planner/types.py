"""The planner's pytrees: what it observes, carries, reports and passes between stages."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax import guidance, mpc, prediction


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
    class_lost () bool: the previous class was known and no valid candidate continues it (the
    consistency factor and the dwell then have nothing to hold; False without guidance);
    class_lengths (K,) J_len of each candidate (GuidanceResult.length, m; inf where invalid; (1,)
    inf without guidance): J_len's choice, without the consistency factor or the dwell, is its
    argmin. With guidance only (None otherwise): class_h (K, P) every candidate's H_ref (zeros
    where invalid) and class_accelerations (K,) its J_acc (inf where invalid), so that any
    selector's choice can be computed from the info (shine_jax.selectors). active_set (N * C,)
    bool: the MPC's constraints with a positive multiplier at its solution (MPC kinds; None for
    the other baselines), in ``mpc.constraints``' order. max_violation () the MPC's worst
    constraint value at its returned plan (``Solution.max_violation``: m for the collision
    constraints and half-planes, m/s for the speed bounds; <= 0 strictly feasible, above
    MPCConfig.tolerance infeasible, then ``fallback``; MPC kinds, None for the other
    baselines; no derivative: it is evaluated on the problem held by stop_gradient).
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
    class_lost: jax.Array
    class_lengths: jax.Array
    class_h: jax.Array | None = None
    class_accelerations: jax.Array | None = None
    active_set: jax.Array | None = None
    max_violation: jax.Array | None = None


@struct.dataclass
class ClassOverride:
    """A class choice imposed on one step (counterfactual branches, shine_lab.branches).

    index () int32: follow candidate `index` when it is >= 0 and valid; hold () bool: otherwise
    follow the least-cost candidate that continues the previously followed class, when one does.
    Where neither applies, the step's own choice stands."""

    index: jax.Array
    hold: jax.Array

    @classmethod
    def none(cls) -> ClassOverride:
        """The override that changes nothing."""
        return cls(index=jnp.full((), -1, jnp.int32), hold=jnp.zeros((), bool))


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
