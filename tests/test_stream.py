"""shine_sim.stream: a refilled batch gives every episode the outcome run_batch gives it."""

import numpy as np
import pytest

FIELDS = ("end_step", "collided", "reached_goal", "timed_out")


@pytest.fixture(scope="module")
def setup():
    from shine_sim import env
    from shine_sim.baselines import SocialForceRobotConfig
    from shine_sim.evaluation import bench

    # The crowd-parameter robot: its episodes end at many different steps (collisions early
    # and late), which is what the refill has to get right.
    planner = bench.make_planner("social_force", robot=SocialForceRobotConfig(variant="crowd"))
    config = env.EnvConfig(plant="kinematic", timeout_steps=200, early_exit=True)
    pool = env.make_scenarios("corridor", seed=0, n_episodes=9, n_peds=12)
    return planner, config, pool, env.run_batch(planner, pool, config)


@pytest.mark.parametrize("slots", [1, 4, 12])  # 12: more slots than episodes (some stay idle)
def test_stream_outcomes_equal_run_batch(setup, slots):
    from shine_sim import stream

    planner, config, pool, batch = setup
    assert len(set(np.asarray(batch.end_step).tolist())) > 2  # episodes end at different steps
    result = stream.run_stream(planner, pool, config, slots=slots, max_steps=5000)
    assert np.asarray(result.finished).all() and np.asarray(result.started).all()
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(result, f)),
                                      np.asarray(getattr(batch, f)), err_msg=f)
    # Every episode stayed finite; its largest commands match the batch's trajectory.
    assert np.asarray(result.finite).all()
    cmd = np.abs(np.asarray(batch.command))  # (E, T, 2), zero after the episode's end
    np.testing.assert_allclose(np.asarray(result.max_speed), cmd[..., 0].max(1), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(result.max_turn_rate), cmd[..., 1].max(1), rtol=1e-6)
    # One slot runs the episodes back to back; more slots refill as episodes end.
    steps = np.asarray(batch.end_step)
    if slots == 1:
        assert int(result.steps) == steps.sum()
    else:
        assert steps.max() <= int(result.steps) < 3 * config.timeout_steps


def test_stream_stops_after_max_steps(setup):
    from shine_sim import stream

    planner, config, pool, batch = setup
    result = stream.run_stream(planner, pool, config, slots=4, max_steps=150)
    assert int(result.steps) == 150
    started, finished = np.asarray(result.started), np.asarray(result.finished)
    assert started[:4].all() and not started[4:].any()  # nothing ends before step 150
    assert not finished.any()
    assert np.asarray(result.finite)[:4].all()  # running episodes report their flags so far
    assert (np.asarray(result.max_speed)[:4] > 0).all()
    with pytest.raises(ValueError, match="positive"):
        stream.run_stream(planner, pool, config, slots=0)
