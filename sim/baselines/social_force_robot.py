"""The Social Force robot, a non-MPC baseline with the planner interface (`init(observation)`,
`step(state, observation)`).

`SocialForceRobot` (docs/reference.md, "Social Force robot"): the robot is one Social Force
agent whose goal is a carrot `carrot_distance` (6 m) ahead on the straight line to the goal (the
goal itself when closer). Each control step it takes one explicit Euler step of a social force
model from its measured world velocity v (cos psi, sin psi), with the observed pedestrians at
their observed velocities (no walls: the robot perceives only pedestrians), and turns the
resulting velocity u into a differential-drive command. Two variants (`variant`):

- "reference" (default): the reference's robot, the social-force policy of its crowd-navigation
  code: one step of `policy` (`REFERENCE_POLICY`: elliptic I with the other's step along its
  walking direction, V = v0 exp(-b / sigma), v0 = 5 m^2/s^2, sigma = 1.5 m, i.e. strength
  v0 / sigma = 3.33 m/s^2 and range 1.5 m; ellipse and integration step 0.25 s; tau 0.5 s; a
  200 degree field of view, weight 0.5 outside it), pedestrians' goals at position + velocity,
  goal force toward the carrot at `desired_speed` (1.5 m/s) and u capped at
  policy.max_speed_factor x desired_speed (1.3 x 1.5 = 1.95 m/s) as that simulator caps speeds.
- "crowd": the crowd's own model (`social_force`: elliptic II, A = 3 m/s^2, B = 0.5 m, the
  control period as step, no cap inside the step), the baseline of earlier versions.

The command, for both:

    omega = clip(wrap(angle(u) - psi) / heading_time, +-omega_max)   (heading_time 0.25 s,
                                                                       omega_max = pi / 1.5)
    v     = min(|u|, v_max)  (v_max 1.5 m/s), and v <= hard_turn_speed (0.2 m/s) when turning hard.

"Turning hard" is defined as the yaw-rate command saturating, |heading error| >= heading_time x
omega_max = pi / 6 (30 deg), `hard_turn_angle`. Speeds are never negative (no reversing).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from shine_jax.numerics import wrap_angle
from shine_jax.planner import Observation, StepInfo
from shine_sim import social_force as sf
from shine_sim.baselines.common import guard_robot, straight_command_info

SOCIAL_FORCE_ROBOT_VARIANTS = ("reference", "crowd")

#: The reference robot's one-step Social Force simulation (docs/reference.md, "Social Force
#: robot"): V = v0 exp(-b / sigma) with v0 = 5, sigma = 1.5 is strength v0 / sigma, range sigma.
REFERENCE_POLICY = sf.SocialForceConfig(
    dt=0.25, tau=0.5, ped_model="elliptic1", strength=5.0 / 1.5, range=1.5, ellipse_dt=0.25,
    anisotropy="fov", fov_phi_deg=100.0, fov_factor=0.5, walls=(), max_speed_factor=1.3)


@dataclasses.dataclass(frozen=True)
class SocialForceRobotConfig:
    """Social Force robot parameters (SI units); `variant` picks the force model: "reference"
    (`policy`, its own step policy.dt) or "crowd" (`social_force`, the control period)."""

    variant: str = "reference"  # "reference" | "crowd"
    carrot_distance: float = 6.0  # m ahead toward the goal
    desired_speed: float = 1.5  # m/s, v0 of the robot's goal force
    v_max: float = 1.5  # m/s
    omega_max: float = math.pi / 1.5  # rad/s
    heading_time: float = 0.25  # s: omega = heading error / heading_time
    hard_turn_angle: float | None = None  # rad; None: heading_time x omega_max (saturation)
    hard_turn_speed: float = 0.2  # m/s, speed cap when turning hard
    social_force: sf.SocialForceConfig = sf.SocialForceConfig(walls=())  # "crowd"
    policy: sf.SocialForceConfig = REFERENCE_POLICY  # "reference"
    horizon_steps: int = 30  # stages of the (straight) plan reported in StepInfo
    plan_dt: float = 0.2  # s per plan stage

    def __post_init__(self):
        if self.variant not in SOCIAL_FORCE_ROBOT_VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of "
                             f"{SOCIAL_FORCE_ROBOT_VARIANTS}")

    @property
    def hard_angle(self) -> float:
        if self.hard_turn_angle is None:
            return self.heading_time * self.omega_max
        return self.hard_turn_angle


@struct.dataclass
class SocialForceRobotState:
    """steps () int32: calls so far (the robot is otherwise memoryless)."""

    steps: jax.Array


class SocialForceRobot:
    """The Social Force robot baseline; pure `init`/`step` (shine_jax.planner.PlannerLike),
    hashable by its config."""

    def __init__(self, config: SocialForceRobotConfig = SocialForceRobotConfig()):
        self.config = config

    def __eq__(self, other) -> bool:
        return type(other) is SocialForceRobot and other.config == self.config

    def __hash__(self) -> int:
        return hash((SocialForceRobot, self.config))

    def init(self, observation: Observation, key: jax.Array | None = None
             ) -> SocialForceRobotState:
        del observation, key  # deterministic: no state to seed
        return SocialForceRobotState(steps=jnp.zeros((), jnp.int32))

    def desired_velocity(self, observation: Observation) -> jax.Array:
        """The one-step Social Force velocity (2,) m/s, world frame."""
        cfg = self.config
        obs = observation
        pose = obs.robot_pose
        dtype = pose.dtype
        p = pose[:2]
        heading = jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
        vel = obs.robot_velocity[0] * heading
        to_goal = obs.goal - p
        dist = jnp.sqrt(jnp.sum(to_goal * to_goal))
        carrot = p + to_goal * (jnp.minimum(dist, cfg.carrot_distance)
                                / jnp.maximum(dist, 1e-9))
        ped_ok = obs.pedestrian_mask & jnp.all(jnp.isfinite(obs.pedestrian_positions), -1) \
            & jnp.all(jnp.isfinite(obs.pedestrian_velocities), -1)
        ped_pos = jnp.where(ped_ok[:, None], obs.pedestrian_positions, 0.0).astype(dtype)
        ped_vel = jnp.where(ped_ok[:, None], obs.pedestrian_velocities, 0.0).astype(dtype)
        agents = sf.CrowdState(  # slot 0 is the robot, the rest the observed pedestrians
            positions=jnp.concatenate([p[None], ped_pos]),
            velocities=jnp.concatenate([vel[None], ped_vel]),
            goals=jnp.concatenate([carrot[None], ped_pos + ped_vel]),
            desired_speed=jnp.concatenate([jnp.full((1,), cfg.desired_speed, dtype),
                                           jnp.ones(ped_ok.shape, dtype)]),
            mask=jnp.concatenate([jnp.ones((1,), bool), ped_ok]))
        if cfg.variant == "crowd":
            acc = sf.forces(agents, None, None, cfg.social_force)[0]
            return vel + cfg.social_force.dt * acc
        u = vel + cfg.policy.dt * sf.forces(agents, None, None, cfg.policy)[0]
        cap = cfg.policy.max_speed_factor * cfg.desired_speed
        speed = jnp.sqrt(jnp.sum(u * u))
        return u * jnp.minimum(1.0, cap / jnp.maximum(speed, 1e-9))

    def step(self, state: SocialForceRobotState, observation: Observation
             ) -> tuple[jax.Array, SocialForceRobotState, StepInfo]:
        """One control period: (command (2,) [v, omega], next state, StepInfo)."""
        cfg = self.config
        obs = observation
        pose = obs.robot_pose
        dtype = pose.dtype
        robot_ok, safe = guard_robot(obs, goal_fill=0.0)
        u = self.desired_velocity(safe)
        speed = jnp.sqrt(jnp.sum(u * u))
        moving = speed > 1e-6
        u_dir = jnp.where(moving, u, jnp.array([1.0, 0.0], dtype))
        err = jnp.where(moving,
                        wrap_angle(jnp.arctan2(u_dir[1], u_dir[0]) - safe.robot_pose[2]), 0.0)
        omega = jnp.clip(err / cfg.heading_time, -cfg.omega_max, cfg.omega_max)
        v = jnp.minimum(speed, cfg.v_max)
        v = jnp.where(jnp.abs(err) >= cfg.hard_angle, jnp.minimum(v, cfg.hard_turn_speed), v)
        command = jnp.where(robot_ok, jnp.stack([v, omega]), 0.0).astype(dtype)

        info = straight_command_info(safe.robot_pose, command, robot_ok=robot_ok,
                                     n_pedestrians=obs.pedestrian_positions.shape[0],
                                     horizon_steps=cfg.horizon_steps, plan_dt=cfg.plan_dt)
        return command, SocialForceRobotState(steps=state.steps + 1), info
