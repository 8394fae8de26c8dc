"""One source per quantity: PlannerConfig owns the shared quantities and every stage uses them;
the closed loop's bodies and control period come from the simulator; a planned pass keeps the
bodies plus the stated allowance apart."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_cli import config as tree_config
from shine_jax import guidance, mpc, network
from shine_jax import planner as pl
from shine_sim import env as env_lib

SMALL = guidance.GuidanceConfig(n_samples=24)


def test_one_limit_reaches_every_stage():
    cfg = pl.PlannerConfig(v_max=1.0, horizon_steps=20, history_steps=6, robot_radius=0.4,
                           guidance=SMALL)
    assert cfg.guidance.max_velocity == cfg.mpc.v_max == 1.0
    assert cfg.guidance.horizon_steps == cfg.mpc.horizon_steps == 20
    assert cfg.guidance.robot_radius == cfg.mpc.robot_radius == 0.4
    assert cfg.network.history_steps == 6
    assert cfg.guidance.n_samples == 24  # the section's own settings are kept
    # A changed copy stays consistent (the sections are refilled, not contradicted).
    again = dataclasses.replace(cfg, v_max=0.8)
    assert again.guidance.max_velocity == again.mpc.v_max == 0.8


def test_a_section_value_is_adopted_by_the_planner():
    cfg = pl.PlannerConfig(mpc=mpc.MPCConfig(v_max=1.0, w_a=0.2))
    assert cfg.v_max == cfg.guidance.max_velocity == 1.0 and cfg.mpc.w_a == 0.2
    # The MPC's pedestrian radius is the planning radius (body + margin), derived.
    assert cfg.mpc.pedestrian_radius == cfg.planning_radius == pytest.approx(0.3)
    cfg = pl.PlannerConfig(network=network.NetworkConfig(history_steps=5))
    assert cfg.history_steps == 5


@pytest.mark.parametrize("kwargs, words", [
    ({"v_max": 1.2, "mpc": mpc.MPCConfig(v_max=1.0)}, ["mpc.v_max = 1.0", "v_max = 1.2"]),
    ({"guidance": guidance.GuidanceConfig(max_velocity=2.0), "mpc": mpc.MPCConfig(v_max=1.0)},
     ["guidance.max_velocity = 2.0", "mpc.v_max = 1.0"]),
    ({"horizon_steps": 10, "guidance": guidance.GuidanceConfig(horizon_steps=12)},
     ["guidance.horizon_steps = 12"]),
    ({"mpc": mpc.MPCConfig(pedestrian_radius=0.4)}, ["mpc.pedestrian_radius = 0.4", "derived"]),
])
def test_a_contradiction_is_one_error(kwargs, words):
    with pytest.raises(ValueError) as e:
        pl.PlannerConfig(**kwargs)
    message = str(e.value)
    assert "\n" not in message and all(w in message for w in words)


def test_the_simulator_couples_bodies_and_period():
    env = env_lib.EnvConfig(robot_radius=0.4, pedestrian_radius=0.25, control_dt=0.1)
    assert env.plant_config.control_dt == env.social_force.dt == 0.1
    cfg = env_lib.couple(env, pl.PlannerConfig())
    assert cfg.guidance.robot_radius == cfg.mpc.robot_radius == 0.4
    assert cfg.pedestrian_radius == 0.25 and cfg.mpc.pedestrian_radius == pytest.approx(0.35)
    assert cfg.mpc.control_period == 0.1 and cfg.network.dt == pytest.approx(0.8)
    # The command-line tree fills the same keys from the same sources.
    tree = tree_config.resolve_tree(tree_config.bench_base(), assignments=[
        "env.robot_radius=0.4", "env.pedestrian_radius=0.25", "env.control_dt=0.1"])
    assert tree.planner == dataclasses.replace(
        cfg, mpc=dataclasses.replace(cfg.mpc, schedule=tree.planner.mpc.schedule))
    assert tree.env.collision_distance == pytest.approx(0.65)


def test_the_default_planner_plans_for_the_simulated_bodies():
    tree = tree_config.resolve_tree(tree_config.shipped_base())
    cfg, env = tree.planner, tree.env
    assert cfg.robot_radius == env.robot_radius == cfg.mpc.robot_radius == 0.325
    assert cfg.pedestrian_radius == env.pedestrian_radius == 0.2
    clearance = cfg.mpc.robot_radius + cfg.mpc.pedestrian_radius
    assert clearance == pytest.approx(env.collision_distance + cfg.pedestrian_margin)
    assert cfg.prediction == "kalman" and env.perception == "tracked"


def test_a_planned_pass_keeps_the_bodies_and_the_allowance_apart():
    """Pedestrians walking at the robot: the default planner's MPC plan never comes closer than
    the simulator's contact distance plus the allowance (up to the solver's tolerance)."""
    cfg = pl.PlannerConfig(kind="lmpcc")
    n = cfg.horizon_steps
    t = cfg.dt * np.arange(n + 1)
    start = np.array([[5.0, 0.1], [8.0, -0.6]])
    velocity = np.array([[-1.0, 0.0], [-0.5, 0.0]])
    peds = start[:, None] + t[:, None] * velocity[:, None]  # (2, N+1, 2)
    problem = mpc.make_problem(jnp.array([0.0, 0.0, 0.0, 1.0]), jnp.array([12.0, 0.0]),
                               jnp.asarray(peds, jnp.float32), config=cfg.mpc)
    solution = jax.jit(mpc.solve, static_argnums=1)(problem, cfg.mpc)
    assert float(solution.max_violation) <= cfg.mpc.tolerance
    gaps = np.linalg.norm(np.asarray(solution.states)[None, 1:, :2] - peds[:, 1:], axis=-1)
    contact = env_lib.EnvConfig().collision_distance
    assert gaps.min() >= contact + cfg.pedestrian_margin - cfg.mpc.tolerance
    assert gaps.min() < contact + cfg.pedestrian_margin + 0.05  # the pass is a close one
