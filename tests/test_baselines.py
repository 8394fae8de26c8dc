"""shine_sim.baselines.SocialForceRobot: the "reference" variant (the reference's social-force
policy) against a float64 numpy reimplementation of that policy's one-step simulation written
here from its formulas (docs/reference.md, "Social Force robot"): potential V = v0 exp(-b / sigma)
differentiated by central differences, elliptic I with the other's step along its walking
direction, field of view, goal force, speed cap, then the differential-drive conversion.
Measured agreement 1e-6 m/s (float32 vs float64); tolerance 1e-4.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax.planner import Observation
from shine_sim import social_force as sf
from shine_sim.baselines import REFERENCE_POLICY, SocialForceRobot, SocialForceRobotConfig

V0, SIGMA, STEP, TAU, SPEED, CAP = 5.0, 1.5, 0.25, 0.5, 1.5, 1.95


def _b(r, y):
    return 0.5 * np.sqrt((np.linalg.norm(r) + np.linalg.norm(r - y)) ** 2 - y @ y)


def _reference_velocity(pose, v, goal, peds, ped_vel):
    """The reference policy's velocity (2,) after one 0.25 s step, float64."""
    p = np.asarray(pose[:2], np.float64)
    vel = v * np.array([math.cos(pose[2]), math.sin(pose[2])])
    to_goal = goal - p
    carrot = p + to_goal * min(np.linalg.norm(to_goal), 6.0) / np.linalg.norm(to_goal)
    e = (carrot - p) / np.linalg.norm(carrot - p)
    force = (SPEED * e - vel) / TAU
    h = 1e-6
    for q, qv in zip(peds, ped_vel, strict=True):
        y = STEP * qv  # |v_b| dt along e_b = v_b / |v_b| (goal = position + velocity)
        r = p - q
        grad = np.array([(V0 * np.exp(-_b(r + h * u, y) / SIGMA)
                          - V0 * np.exp(-_b(r - h * u, y) / SIGMA)) / (2 * h) for u in np.eye(2)])
        f = -grad
        toward = -f
        w = 1.0 if e @ toward > np.linalg.norm(toward) * math.cos(math.radians(100.0)) else 0.5
        force = force + w * f
    u = vel + STEP * force
    return u * min(1.0, CAP / np.linalg.norm(u))


def _reference_command(pose, u):
    err = math.atan2(u[1], u[0]) - pose[2]
    err = math.atan2(math.sin(err), math.cos(err))
    omega = float(np.clip(err / 0.25, -math.pi / 1.5, math.pi / 1.5))
    v = min(float(np.linalg.norm(u)), 1.5)
    if abs(err) >= math.pi / 6:
        v = min(v, 0.2)
    return np.array([v, omega])


#: Hand-made states: (pose, speed v, goal, pedestrians, their velocities).
STATES = [
    # head-on, slightly to the robot's left
    ((0.0, 0.0, 0.0), 1.2, (30.0, 0.0), [(2.0, 0.3)], [(-1.4, 0.0)]),
    # two oncoming, one crossing from the right, one behind (outside the field of view)
    ((3.0, 0.5, 0.2), 1.0, (30.0, 0.0), [(5.0, 0.0), (6.0, 1.5), (4.5, -1.2), (1.5, 0.4)],
     [(-1.3, 0.1), (-1.0, -0.2), (0.2, 1.1), (1.4, 0.0)]),
    # near the goal (carrot = goal), a standing pedestrian close ahead, robot turned away
    ((27.0, -1.0, 0.8), 0.6, (30.0, 0.0), [(28.0, -0.6), (26.0, 1.0)], [(0.0, 0.0), (0.5, -0.5)]),
]


def _observation(pose, v, goal, peds, ped_vel, slots=6):
    n = len(peds)
    pos = np.full((slots, 2), np.nan)
    vel = np.full((slots, 2), np.nan)
    pos[:n], vel[:n] = peds, ped_vel
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return Observation(robot_pose=f32(pose), robot_velocity=f32([v, 0.0]), goal=f32(goal),
                       pedestrian_positions=f32(pos), pedestrian_velocities=f32(vel),
                       pedestrian_mask=jnp.arange(slots) < n)


@pytest.mark.parametrize("index", range(len(STATES)))
def test_reference_variant_matches_numpy_policy(index):
    pose, v, goal, peds, ped_vel = STATES[index]
    robot = SocialForceRobot()
    assert robot.config.variant == "reference"
    obs = _observation(pose, v, goal, peds, ped_vel)
    ours = np.asarray(jax.jit(robot.desired_velocity)(obs))
    ref = _reference_velocity(np.asarray(pose), v, np.asarray(goal), np.asarray(peds, float),
                              np.asarray(ped_vel, float))
    free = _reference_velocity(np.asarray(pose), v, np.asarray(goal), np.zeros((0, 2)),
                               np.zeros((0, 2)))
    assert np.abs(ref - free).max() > 0.05  # the pedestrians matter in every state
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-4)
    command, _, _ = jax.jit(robot.step)(robot.init(obs), obs)
    np.testing.assert_allclose(np.asarray(command), _reference_command(pose, ref), atol=1e-4)


def test_reference_policy_parameters():
    p = REFERENCE_POLICY
    assert (p.ped_model, p.anisotropy, p.walls) == ("elliptic1", "fov", ())
    assert p.strength * p.range == pytest.approx(V0) and p.range == SIGMA
    assert p.dt == p.ellipse_dt == STEP and p.fov_phi_deg == 100.0 and p.fov_factor == 0.5
    assert p.max_speed_factor * SocialForceRobotConfig().desired_speed == pytest.approx(CAP)


def test_speed_cap_binds():
    """A pedestrian close behind pushes the robot forward beyond 1.3 x 1.5 m/s: u is capped."""
    obs = _observation((0.0, 0.0, 0.0), 1.9, (30.0, 0.0), [(-0.6, 0.0)], [(1.9, 0.0)])
    u = np.asarray(jax.jit(SocialForceRobot().desired_velocity)(obs))
    assert np.linalg.norm(u) == pytest.approx(CAP, rel=1e-5)


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# the Social Force robot in CI: tests/test_bench.py's
# end-to-end run.
@pytest.mark.slow
def test_crowd_variant_is_the_former_robot():
    """variant="crowd": one step of the crowd's own model at the control period, uncapped."""
    cfg = SocialForceRobotConfig(variant="crowd")
    pose, v, goal, peds, ped_vel = STATES[1]
    obs = _observation(pose, v, goal, peds, ped_vel)
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    n = len(peds)
    to_goal = np.asarray(goal) - pose[:2]
    carrot = np.asarray(pose[:2]) + 6.0 * to_goal / np.linalg.norm(to_goal)
    agents = sf.CrowdState(
        positions=jnp.asarray(np.vstack([pose[:2], peds]), jnp.float32),
        velocities=jnp.asarray(np.vstack([v * heading, ped_vel]), jnp.float32),
        goals=jnp.asarray(np.vstack([carrot, np.asarray(peds) + ped_vel]), jnp.float32),
        desired_speed=jnp.asarray([1.5] + [1.0] * n, jnp.float32),
        mask=jnp.ones(n + 1, bool))
    acc = sf.forces(agents, None, None, cfg.social_force)[0]
    expected = np.asarray(agents.velocities[0] + cfg.social_force.dt * acc)
    np.testing.assert_allclose(np.asarray(jax.jit(SocialForceRobot(cfg).desired_velocity)(obs)),
                               expected,
                               rtol=1e-6, atol=1e-6)
    assert np.abs(expected - np.asarray(SocialForceRobot().desired_velocity(obs))).max() > 0.01


def test_variant_from_the_config_tree():
    from shine_cli.config import ConfigError, resolve_tree

    tree = resolve_tree(assignments=["social_force_robot.variant=crowd"])
    assert tree.social_force_robot.variant == "crowd"
    assert tree.social_force_robot.policy == REFERENCE_POLICY  # not the derived control period
    assert tree.social_force_robot.social_force.dt == tree.env.control_dt
    with pytest.raises(ConfigError):
        resolve_tree(assignments=["social_force_robot.variant=nonsense"])
    with pytest.raises(ValueError):
        dataclasses.replace(SocialForceRobotConfig(), variant="nonsense")
