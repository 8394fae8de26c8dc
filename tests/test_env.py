"""shine_sim.env (closed loop) and shine_sim.baselines (Social Force robot).

- Bookkeeping against hand-computed expectations: a robot driving straight at 1 m/s into a
  pedestrian walking straight at it at 1 m/s (pedestrians not reacting) collides at the first
  step whose centre distance is < 0.525 m, computed here from `shine_sim.plant.rollout` and the
  pedestrian's exact straight line (step 56, margin 15 mm either side); afterwards everything is
  frozen. An unreachable goal gives a timeout at T with every row active.
- run_batch (jit + vmap) equals a loop of jitted run_episode to 1e-5 (float rounding).
- The Social Force robot reaches goals in an empty corridor and behind it (turning on the spot at
  <= 0.2 m/s), with commands inside v in [0, 1.5], |omega| <= pi/1.5.
- The MJX planar plant gives the kinematic plant's trajectories to 1e-3 m (one small episode).
- No NaN or inf in any float field of any trajectory.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax.planner import StepInfo
from shine_sim import env
from shine_sim import scenarios as sc
from shine_sim.baselines import SocialForceRobot
from shine_sim.plant import KinematicPlant, rollout

KIN = env.EnvConfig(plant="kinematic", timeout_steps=40)
LOOP = env.EnvConfig(plant="kinematic", timeout_steps=80, pedestrians_react_to_robot=False)
ROBOT = SocialForceRobot()
# One compile per (planner, config, shapes), shared by the tests below.
episode = jax.jit(env.run_episode, static_argnums=(0, 2))


class ConstantPlanner:
    """Sends the same command every step (hashable by it: a static jit argument)."""

    def __init__(self, v: float, omega: float = 0.0):
        self.command = (v, omega)

    def __eq__(self, other):
        return isinstance(other, ConstantPlanner) and other.command == self.command

    def __hash__(self):
        return hash(self.command)

    def init(self, observation):
        return jnp.zeros((), jnp.int32)

    def step(self, state, observation):
        p = observation.pedestrian_positions.shape[0]
        f = jnp.zeros((), jnp.float32)
        info = StepInfo(
            h=jnp.ones((p,)), has_class=jnp.ones((), bool), class_index=jnp.zeros((), jnp.int32),
            n_classes=jnp.ones((), jnp.int32), guidance_status=jnp.zeros((), jnp.int32),
            mpc_feasible=jnp.ones((), bool), fallback=jnp.zeros((), bool),
            invalid_input=jnp.zeros((), bool), objective=f, plan=jnp.zeros((31, 2)),
            reference=jnp.zeros((31, 2)), guidance_paths=jnp.zeros((1, 31, 2)),
            guidance_valid=jnp.zeros((1,), bool), class_costs=jnp.zeros((1,)),
            class_changed=jnp.zeros((), bool), class_lost=jnp.zeros((), bool),
            class_lengths=jnp.zeros((1,)))
        return jnp.asarray(self.command, jnp.float32), state + 1, info


def _assert_finite(traj: env.Trajectory):
    for name, x in vars(traj).items():
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating):
            assert np.isfinite(x).all(), name


def _one_of_three(traj: env.Trajectory):
    flags = np.stack([traj.reached_goal, traj.collided, traj.timed_out]).astype(int)
    np.testing.assert_array_equal(flags.sum(0), 1)


STRAIGHT = ConstantPlanner(1.0)


@pytest.fixture(scope="module")
def corridor_batch():
    return env.make_scenarios("corridor", seed=2, n_episodes=3, n_peds=4)


def _single_ped(robot_start=(0.0, 0.0, 0.0), goal=(10.0, 0.0), ped=(6.0, 0.0),
                ped_goal=(-30.0, 0.0), speed=1.0) -> sc.Scenario:
    return sc.build(robot_start, goal, [ped], [ped_goal], [speed], goal_radius=0.5)


def test_head_on_collision_is_detected_at_the_right_step_and_frozen():
    traj = episode(STRAIGHT, _single_ped(), LOOP)
    _assert_finite(traj)

    kin = KinematicPlant()
    _, poses = rollout(kin, kin.reset(0.0, 0.0, 0.0), jnp.tile(jnp.array([[1.0, 0.0]]), (80, 1)))
    ped = np.stack([6.0 - 0.05 * np.arange(81), np.zeros(81)], -1)
    dist = np.linalg.norm(np.asarray(poses)[:, :2] - ped, axis=-1)
    k = int(np.argmax(dist < 0.525))
    assert k == 56 and dist[k] < 0.51 and dist[k - 1] > 0.54

    assert bool(traj.collided) and not bool(traj.reached_goal) and not bool(traj.timed_out)
    assert int(traj.end_step) == k
    np.testing.assert_array_equal(traj.active, np.arange(81) <= k)
    np.testing.assert_allclose(traj.robot_pose[: k + 1], poses[: k + 1], atol=1e-5)
    np.testing.assert_allclose(traj.pedestrian_positions[: k + 1, 0], ped[: k + 1], atol=1e-4)
    frozen = lambda x: np.testing.assert_array_equal(x[k:], np.broadcast_to(x[k], x[k:].shape))
    frozen(np.asarray(traj.robot_pose))
    frozen(np.asarray(traj.pedestrian_positions))
    np.testing.assert_array_equal(traj.command[:k], np.tile([1.0, 0.0], (k, 1)))
    np.testing.assert_array_equal(traj.command[k:], 0.0)
    np.testing.assert_array_equal(traj.robot_velocity[k + 1:], 0.0)
    np.testing.assert_array_equal(traj.pedestrian_velocities[k + 1:], 0.0)
    np.testing.assert_array_equal(traj.has_class, np.arange(80) < k)
    np.testing.assert_array_equal(traj.selected_h[:k], 1.0)
    np.testing.assert_array_equal(traj.selected_h[k:], 0.0)
    np.testing.assert_array_equal(traj.n_classes, (np.arange(80) < k).astype(np.int32))
    assert not np.asarray(traj.fallback).any()
    assert not np.asarray(traj.differs_from_len).any()  # its only candidate is followed


def test_len_choice_differs_compares_the_followed_class_with_the_shortest():
    """differs_from_len: a class is followed and it is not the valid candidate of least J_len
    (inf marks invalid slots, NaN ranks last, ties go to the first)."""
    info = ConstantPlanner(1.0).step(0, env.observe(
        env.make_plant("kinematic").reset(0.0, 0.0, 0.0), _single_ped().crowd,
        jnp.zeros(2)))[2]

    def differs(index, lengths, has_class=True):
        return bool(env.len_choice_differs(info.replace(
            class_index=jnp.asarray(index, jnp.int32), has_class=jnp.asarray(has_class),
            class_lengths=jnp.asarray(lengths, jnp.float32))))

    inf, nan = math.inf, math.nan
    assert not differs(1, [5.0, 4.0, inf])
    assert differs(0, [5.0, 4.0, inf])
    assert not differs(2, [nan, 4.0, 3.9]) and differs(0, [nan, 4.0, 3.9])
    assert differs(1, [4.0, 4.0])  # tie: J_len takes the first
    assert not differs(0, [5.0, 4.0], has_class=False)  # nothing followed
    assert not differs(0, [inf, inf])  # no valid candidate
    assert not bool(env.len_choice_differs(info))  # its only candidate is the one followed


def test_timeout_when_the_goal_is_out_of_reach():
    scenario = _single_ped(goal=(30.0, 0.0), ped=(5.0, 3.0), ped_goal=(-30.0, 3.0))
    traj = episode(STRAIGHT, scenario, LOOP)
    _assert_finite(traj)
    assert bool(traj.timed_out) and not bool(traj.collided) and not bool(traj.reached_goal)
    assert int(traj.end_step) == LOOP.timeout_steps
    assert np.asarray(traj.active).all() and traj.active.shape == (81,)
    assert traj.command.shape == (80, 2) and traj.pedestrian_positions.shape == (81, 1, 2)


def test_goal_is_reached_at_the_first_step_inside_the_radius():
    traj = episode(STRAIGHT, _single_ped(goal=(1.0, 0.0), ped=(5.0, 3.0)), LOOP)
    k = int(traj.end_step)
    x = np.asarray(traj.robot_pose[:, 0])
    assert bool(traj.reached_goal) and x[k] > 0.5 >= x[k - 1]
    assert not np.asarray(traj.active[k + 1:]).any()


def test_env_applies_goal_switches():
    s = sc.head_on_switch().replace(robot_start=jnp.array([0.0, 20.0, 0.0]))  # out of the way
    traj = episode(STRAIGHT, s, LOOP)
    y = np.asarray(traj.pedestrian_positions[:, 0, 1])
    np.testing.assert_allclose(y[:41], 0.3, atol=1e-6)  # the switch is at 2 s = step 40
    assert y[-1] < 0.0 and bool(traj.timed_out)


def test_run_batch_equals_a_loop_of_run_episode(corridor_batch):
    batch = env.run_batch(ROBOT, corridor_batch, KIN)
    _assert_finite(batch)
    _one_of_three(batch)
    assert batch.robot_pose.shape == (3, 41, 3) and batch.selected_h.shape == (3, 40, 4)
    assert batch.end_step.dtype == jnp.int32 and batch.n_classes.dtype == jnp.int32
    for e in range(3):
        single = episode(ROBOT, jax.tree.map(lambda x, e=e: x[e], corridor_batch), KIN)
        jax.tree.map(lambda a, b, e=e: np.testing.assert_allclose(a[e], b, atol=1e-5),
                     batch, single)
    again = env.run_batch(ROBOT, corridor_batch, KIN)  # cached: same planner, config and shape
    jax.tree.map(np.testing.assert_array_equal, again, batch)
    _check_commands(batch)


def _check_commands(traj: env.Trajectory):
    cmd = np.asarray(traj.command)[np.asarray(traj.active[..., 1:])]
    v, w = cmd[:, 0], cmd[:, 1]
    assert (v >= 0).all() and (v <= 1.5 + 1e-6).all()
    assert (np.abs(w) <= math.pi / 1.5 + 1e-6).all()
    hard = np.abs(w) >= math.pi / 1.5 - 1e-6
    assert (v[hard] <= 0.2 + 1e-6).all()
    return v, w, hard


def test_social_force_robot_reaches_goals(corridor_batch):
    config = dataclasses.replace(KIN, timeout_steps=400)
    first = jax.tree.map(lambda x: x[0], corridor_batch)
    empty = first.replace(crowd=first.crowd.replace(mask=jnp.zeros_like(first.crowd.mask)))
    traj = episode(ROBOT, empty, config)
    _assert_finite(traj)
    assert bool(traj.reached_goal)
    # 25 m at <= 1.5 m/s: at least 334 steps; with a straight run, well before 400.
    assert 334 < int(traj.end_step) < 380
    v, _, _ = _check_commands(traj)
    assert v.max() > 1.49
    np.testing.assert_allclose(traj.robot_pose[:, 1], 0.0, atol=1e-5)

    # A goal behind the robot (same corridor walls and slots: the same compiled loop).
    behind = sc.pad(sc.build((0.0, 0.0, 0.0), (-3.0, 2.0), [[30.0, 0.0]], [[35.0, 0.0]],
                             [1.0], goal_radius=0.5, walls=empty.walls), 4)
    behind = behind.replace(crowd=behind.crowd.replace(mask=jnp.zeros(4, bool)))
    traj = episode(ROBOT, behind, config)
    _assert_finite(traj)
    assert bool(traj.reached_goal) and int(traj.end_step) < 200
    _, w, hard = _check_commands(traj)
    assert hard[:5].all() and w[0] > 0  # turns left, at the yaw-rate limit, slowly


def test_mjx_planar_plant_matches_the_kinematic_plant(corridor_batch):
    pytest.importorskip("mujoco")
    scenario = jax.tree.map(lambda x: x[1], corridor_batch)
    kin = episode(ROBOT, scenario, KIN)
    mjx = episode(ROBOT, scenario, dataclasses.replace(KIN, plant="planar"))
    _assert_finite(mjx)
    assert env.make_plant("planar") is env.make_plant("planar")  # built once, reused
    np.testing.assert_allclose(mjx.robot_pose, kin.robot_pose, atol=1e-3)
    np.testing.assert_allclose(mjx.pedestrian_positions, kin.pedestrian_positions, atol=1e-3)
    assert float(mjx.robot_pose[-1, 0]) > 1.0  # it did move


def test_early_exit_equals_scan():
    """EnvConfig.early_exit (while_loop until every episode ended) gives the scan's result."""
    import numpy as np

    from shine_sim import baselines, env

    planner = baselines.SocialForceRobot()
    scen = env.make_scenarios("corridor", seed=1, n_episodes=3, n_peds=4)
    base = env.EnvConfig(plant="kinematic", timeout_steps=400)
    a = env.run_batch(planner, scen, base)
    b = env.run_batch(planner, scen, dataclasses.replace(base, early_exit=True))
    for name in a.__dataclass_fields__:
        np.testing.assert_allclose(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)),
                                   atol=1e-5, err_msg=name)
