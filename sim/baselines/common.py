"""What the non-MPC baselines (the Social Force robot, DRL) share: the guard against a bad
observation and the StepInfo of a planner without guidance or MPC."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from shine_jax.planner import Observation, StepInfo


def guard_robot(observation: Observation, *, goal_fill: float
                ) -> tuple[jax.Array, Observation]:
    """(robot_ok () bool, the observation with a non-finite robot pose, velocity or goal
    replaced: pose and velocity by 0, goal by goal_fill) for planners that map an observation
    straight to a command; the caller zeroes the command where not robot_ok."""
    pose, velocity, goal = observation.robot_pose, observation.robot_velocity, observation.goal
    robot_ok = (jnp.all(jnp.isfinite(pose)) & jnp.all(jnp.isfinite(velocity))
                & jnp.all(jnp.isfinite(goal)))
    return robot_ok, observation.replace(
        robot_pose=jnp.where(robot_ok, pose, 0.0),
        robot_velocity=jnp.where(robot_ok, velocity, 0.0),
        goal=jnp.where(robot_ok, goal, goal_fill))


def straight_command_info(pose: jax.Array, command: jax.Array, *, robot_ok: jax.Array,
                          n_pedestrians: int, horizon_steps: int, plan_dt: float) -> StepInfo:
    """StepInfo of a planner without guidance or MPC (Social Force robot, DRL): no class, the
    plan the command held for horizon_steps periods of plan_dt seconds along the heading
    (horizon_steps + 1, 2) as plan and reference, invalid_input = ~robot_ok. pose (3,) [x, y,
    theta], command (2,) [v, omega]."""
    dtype = pose.dtype
    heading = jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
    t = plan_dt * jnp.arange(horizon_steps + 1, dtype=dtype)
    plan = pose[:2] + (t * command[0])[:, None] * heading
    return StepInfo(
        h=jnp.zeros((n_pedestrians,), dtype), has_class=jnp.zeros((), bool),
        class_index=jnp.full((), -1, jnp.int32), n_classes=jnp.zeros((), jnp.int32),
        guidance_status=jnp.full((), -1, jnp.int32), mpc_feasible=jnp.ones((), bool),
        fallback=jnp.zeros((), bool), invalid_input=~robot_ok,
        objective=jnp.zeros((), dtype), plan=plan, reference=plan,
        guidance_paths=jnp.zeros((1, horizon_steps + 1, 2), dtype),
        guidance_valid=jnp.zeros((1,), bool), class_costs=jnp.full((1,), jnp.inf, dtype),
        class_changed=jnp.zeros((), bool), class_lost=jnp.zeros((), bool),
        class_lengths=jnp.full((1,), jnp.inf, dtype))
