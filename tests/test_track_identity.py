"""Track identity: a slot that changes hands produces no phantom pedestrian in the planner's
prediction when the observation says so (pedestrian_new_track), and the closed loop runs the
planner behind the tracker model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import planner as pl
from shine_sim import env as env_lib
from shine_sim import perception
from shine_sim.scenarios import head_on_switch


def _observation(position, new_track):
    return pl.Observation(
        robot_pose=jnp.zeros(3), robot_velocity=jnp.zeros(2), goal=jnp.array([10.0, 0.0]),
        pedestrian_positions=jnp.asarray([position], jnp.float32),
        pedestrian_velocities=jnp.zeros((1, 2)), pedestrian_mask=jnp.ones(1, bool),
        pedestrian_new_track=jnp.asarray([new_track]))


def _predicted_speeds(use_flag: bool) -> np.ndarray:
    """Person A walks at 1 m/s for 2 s in slot 0, then the slot holds person B, standing at
    (3, 2); the filter's predicted speed of slot 0 after the switch."""
    cfg = pl.PlannerConfig(kind="lmpcc", prediction="kalman")
    predict = jax.jit(lambda s, o: pl.predict(cfg, s, o))
    state = pl.initial_state(cfg, _observation([0.0, 0.0], False))
    speeds = []
    for k in range(80):
        t = k * cfg.control_period
        switch = k >= 40
        obs = _observation([3.0, 2.0] if switch else [t, 0.0], use_flag and k == 40)
        predicted = predict(state, obs)
        state = state.replace(kalman=predicted.kalman,
                              pedestrian_buffer=predicted.pedestrian_buffer,
                              pedestrian_present=predicted.pedestrian_present)
        if switch:
            step = predicted.obstacles[0, 1] - predicted.obstacles[0, 0]
            speeds.append(float(jnp.linalg.norm(step)) / cfg.dt)
    return np.array(speeds)


def test_a_slot_switch_makes_no_phantom_velocity():
    flagged, unflagged = _predicted_speeds(True), _predicted_speeds(False)
    assert flagged.max() < 0.5  # B stands still
    assert unflagged.max() > 2.0  # without the flag, A's track is dragged across to B


def test_the_history_forgets_the_previous_person():
    cfg = pl.PlannerConfig(kind="lmpcc")
    state = pl.initial_state(cfg, _observation([0.0, 0.0], False))
    state = state.replace(pedestrian_present=jnp.ones_like(state.pedestrian_present))
    predicted = pl.predict(cfg, state, _observation([3.0, 2.0], True))
    present = np.asarray(predicted.pedestrian_present[0])
    assert present[-1] and not present[:-1].any()


@pytest.mark.slow  # 12 s of CI; the slot reset is tested above and in test_prediction.py
def test_the_closed_loop_runs_behind_the_tracker():
    cfg = pl.PlannerConfig(kind="lmpcc", prediction="kalman", unguided_backup=False)
    planner = pl.Planner(cfg)
    tracker = perception.PerceptionConfig(n_slots=4)
    env = env_lib.EnvConfig(plant="kinematic", timeout_steps=40, perception="tracked",
                            tracker=tracker)
    traj = jax.jit(lambda s: env_lib.run_episode(planner, s, env))(head_on_switch())
    assert np.isfinite(np.asarray(traj.robot_pose)).all()
    seen = env_lib.seen_by(planner, env)
    assert isinstance(seen, perception.Perceived) and seen.config is planner.config
    state = seen.init(env_lib.observe(env_lib.make_plant("kinematic").reset(0.0, 0.0, 0.0),
                                      head_on_switch().crowd, jnp.array([10.0, 0.0])))
    assert state.planner.pedestrian_present.shape[0] == tracker.n_slots
    assert env_lib.seen_by(planner, env_lib.EnvConfig()) is planner
