"""shine_train.replay_scenarios: the screen, the episodes, sampling; one test on ETH."""

import dataclasses

import numpy as np
import pytest

from shine_sim.recorded import FAR
from shine_train import eth_ucy
from shine_train import replay_scenarios as rs

DT = 0.4
F = 26  # frames 0..25: 10 s


def _line(start, velocity, frames):
    """Positions (F, 2) walking from `start` at `velocity` m/s, present at `frames`."""
    t = (np.arange(F) - frames[0]) * DT
    xy = np.asarray(start, float) + t[:, None] * np.asarray(velocity, float)
    here = np.zeros(F, bool)
    here[list(frames)] = True
    return xy, here


def _tracks():
    """Six hand-made tracks (F, 6, 2), (F, 6) at 0.4 s."""
    full = range(F)
    loiter_x = 1.5 - 1.5 * np.cos(np.arange(F) * DT * 2 * np.pi / 3.0)  # 0..3 m and back
    tracks = [
        _line((0, 0), (1.2, 0), full),          # 0 walker: 12 m in 10 s, meets 1 and 4
        _line((12, 2), (-1.2, 0), full),        # 1 walker the other way, 2 m to the side
        (np.stack([loiter_x, np.full(F, -2.5)], -1), np.ones(F, bool)),  # 2 loiterer
        _line((0, -4), (1.2, 0), range(13)),    # 3 short: 4.8 s
        _line((2.4, 0.5), (1.2, 0), range(5, F)),  # 4 starts 0.5 m beside the walker
        _line((-12.5, 5), (2.5, 0), full),      # 5 runner: 2.5 m/s
    ]
    return np.stack([t[0] for t in tracks], 1), np.stack([t[1] for t in tracks], 1)


CONFIG = rs.ReplayConfig(max_timeout_s=30.0, max_peds=3)


def test_screen_rejects_loiterer_short_runner_and_crowded_start():
    pos, here = _tracks()
    screen = rs.screen_tracks(pos, here, config=CONFIG)
    assert screen.accepted.tolist() == [True, True, False, False, False, False]
    assert screen.counts() == {"candidates": 6, "duration": 1, "path_length": 0,
                               "displacement": 1, "speed": 1, "encounter": 0,
                               "start_clearance": 1, "max_duration": 0, "accepted": 2}
    s = screen.stats
    np.testing.assert_allclose(s["duration"][[0, 3, 4]], [10.0, 4.8, 8.0])
    np.testing.assert_allclose(s["path_length"][0], 12.0)
    np.testing.assert_allclose(s["displacement"][2], 1.5 - 1.5 * np.cos(10 * 2 * np.pi / 3),
                               atol=1e-9)
    np.testing.assert_allclose(s["mean_speed"][[0, 5]], [1.2, 2.5])
    np.testing.assert_allclose(s["start_gap"][[0, 4]], [2.5, 0.5])  # 0: the loiterer at t = 0
    np.testing.assert_allclose(s["nearest"][0], 0.5)
    # each rule on its own: the loiterer walks 20 m but ends 2.25 m from its start; the runner
    # meets nobody within 3 m
    assert screen.failures()["displacement"] == 1
    assert screen.passed["encounter"].tolist() == [True, True, True, True, True, False]
    # a stricter encounter radius rejects the walkers (nearest 0.5 m and 2 m): 0 keeps 4 beside
    strict = rs.screen_tracks(pos, here, config=dataclasses.replace(CONFIG, encounter_radius=1.0))
    assert strict.accepted.tolist() == [True, False, False, False, False, False]


def test_episode_start_heading_goal_timing_and_slots():
    pos, here = _tracks()
    ep = rs.episodes_from_tracks(pos, here, [0, 1], config=CONFIG, scene="toy", recording="toy")
    assert len(ep) == 2 and ep.scene == ("toy", "toy")
    np.testing.assert_allclose(ep.robot_start, [[0, 0, 0], [12, 2, np.pi]], atol=1e-6)
    np.testing.assert_allclose(ep.goal, [[12, 0], [0, 2]], atol=1e-6)
    np.testing.assert_allclose(ep.human_time, [10.0, 10.0])
    np.testing.assert_allclose(ep.human_path_length, [12.0, 12.0], atol=1e-5)
    # the human's own least distance to anyone: 0 walks 0.5 m beside 4; 1 passes 4 at 1.5 m
    np.testing.assert_allclose(ep.human_nearest, [0.5, 1.5], atol=1e-4)
    assert ep.timeout_steps.tolist() == [400, 400]  # 2 x 10 s at 0.05 s
    assert ep.crowd.positions.shape == (2, 3, 601, 2)  # T = 30 s / 0.05 s
    # five others overlap the window; the 3 nearest the walker in space-time take the slots:
    # 4 (0.5 m), 1 (2 m, passing at t = 5 s), 2 (2.5 m); then 3 (4 m) and 5 are dropped
    assert ep.n_truncated[0] == 2
    np.testing.assert_allclose(ep.nearest_dropped[0], 4.0, atol=1e-5)
    c = ep.crowd
    # slot 0 holds track 4: from frame 5 (row 40) at (2.4, 0.5), 1.2 m/s after its first row
    assert not c.present[0, 0, 39] and c.present[0, 0, 40]
    np.testing.assert_allclose(c.positions[0, 0, 40], [2.4, 0.5], atol=1e-5)
    np.testing.assert_allclose(c.velocities[0, 0, [40, 41]], [[0, 0], [1.2, 0]], atol=1e-4)
    # slot 1 holds track 1 (present rows 0..200 = 10 s), at (6, 2) at t = 5 s
    np.testing.assert_array_equal(c.present[0, 1], np.arange(601) <= 200)
    np.testing.assert_allclose(c.positions[0, 1, 100], [6.0, 2.0], atol=1e-5)
    # rows after the timeout are absent, far away and still
    assert not c.present[:, :, 401:].any()
    assert (c.positions[0, 2, 401:] == [FAR + 20, FAR]).all()
    assert (c.velocities[:, :, 401:] == 0).all()


def test_padding_masks_and_the_human_is_not_in_the_crowd():
    pos, here = _tracks()
    config = dataclasses.replace(CONFIG, max_peds=8, timeout_factor=1.0)
    ep = rs.episodes_from_tracks(pos, here, [0], config=config)
    c = ep.crowd
    assert ep.timeout_steps[0] == 200 and ep.n_truncated[0] == 0
    assert ep.nearest_dropped[0] == FAR
    assert c.present[0].any(-1).tolist() == [True] * 5 + [False] * 3  # 5 others, 3 padding
    np.testing.assert_allclose(c.positions[0, 5:, 0], [[FAR + 50, FAR], [FAR + 60, FAR],
                                                       [FAR + 70, FAR]])
    # no slot replays the walker itself (it would sit on the robot's start at t = 0)
    start = ep.robot_start[0, :2]
    gaps = np.linalg.norm(c.positions[0, :, 0] - start, axis=-1)
    assert (gaps[c.present[0, :, 0]] >= 2.5 - 1e-6).all()


def test_heading_skips_jitter_and_config_checks():
    pos, here = _tracks()
    pos = pos.copy()
    pos[0, 0] = (0.1, -0.05)  # the walker jitters: its first step is 0.07 m, off its line
    pos[1, 0] = (0.15, 0.0)
    ep = rs.episodes_from_tracks(pos, here, [0], config=CONFIG)
    # the first later sample >= 0.25 m away is frame 2 at (0.96, 0)
    np.testing.assert_allclose(ep.robot_start[0, 2], np.arctan2(0.05, 0.86), atol=1e-6)
    with pytest.raises(ValueError):
        rs.ReplayConfig(file_dt=(("nope.txt", 0.4),))
    with pytest.raises(ValueError):
        rs.ReplayConfig(max_timeout_s=30.01)
    assert rs.ReplayConfig().source_dt("biwi_eth.txt") == pytest.approx(2 / 3)
    assert rs.ReplayConfig().source_dt("biwi_hotel.txt") == 0.4


def test_sample_spreads_over_scenes_and_is_seeded():
    assert rs._quotas([1, 10, 10], 9) == [1, 4, 4]
    assert rs._quotas([5, 5], 3) == [2, 1]
    pos, here = _tracks()
    base = rs.episodes_from_tracks(pos, here, [0, 1, 0, 1, 0], config=CONFIG)
    sets = {"a": dataclasses.replace(base.take([0, 1]), scene=("a", "a")),
            "b": dataclasses.replace(base, scene=("b",) * 5)}
    picked = rs.sample(["a", "b"], 4, 0, sets=sets)
    assert picked.scene == ("a", "a", "b", "b")
    assert picked.crowd.present.shape == (4, 3, 601)
    picked = rs.sample(["a", "b"], 6, 3, sets=sets)
    assert picked.scene == ("a",) * 2 + ("b",) * 4
    again = rs.sample(["a", "b"], 6, 3, sets=sets)
    np.testing.assert_array_equal(picked.robot_start, again.robot_start)
    with pytest.raises(ValueError, match="only 7"):
        rs.sample(["a", "b"], 8, 0, sets=sets)


def test_eth_replay_matches_the_recording(data_dir):
    rec = eth_ucy.load_scene("eth", data_dir)[0]
    config = rs.ReplayConfig()
    ep = rs.build("eth", data_dir=data_dir, config=config)
    counts = ep.screen["eth"]
    assert counts["candidates"] == rec.n_tracks == 360
    assert counts["accepted"] == len(ep) == 129
    assert sum(counts[r] for r in rs.RULES) + counts["accepted"] == counts["candidates"]
    dt = config.source_dt("biwi_eth.txt")
    for e in range(0, len(ep), 16):
        p = int(np.flatnonzero(rec.track_ids == ep.track_id[e])[0])
        own = rec.positions[rec.present[:, p], p]
        np.testing.assert_allclose(ep.robot_start[e, :2], own[0], atol=1e-5)
        np.testing.assert_allclose(ep.goal[e], own[-1], atol=1e-5)
        assert ep.human_time[e] >= 8.0 and len(own) == round(ep.human_time[e] / dt) + 1
        assert 0.5 <= ep.human_path_length[e] / ep.human_time[e] <= 1.8
    c = ep.crowd
    assert np.isfinite(c.positions).all() and np.isfinite(c.velocities).all()
    assert (ep.timeout_steps <= config.n_steps).all()
    rows = np.arange(config.n_steps + 1)
    assert not (c.present & (rows > ep.timeout_steps[:, None, None])).any()
    # the replayed crowd walks at human speeds at the annotation's timing (about 2.5 m/s at 0.4 s)
    speed = np.linalg.norm(c.velocities[c.present], axis=-1)
    assert 1.0 < np.median(speed[speed > 0.2]) < 1.8


def test_human_contacts_count_the_recorded_humans_closer_than_the_bodies():
    from types import SimpleNamespace

    from shine_sim.evaluation import bench

    pos, here = _tracks()
    ep = rs.episodes_from_tracks(pos, here, [0, 1], config=CONFIG, scene="toy", recording="toy")
    scenarios = rs.to_scenarios(ep)
    per_episode = {"success": np.array([True, False]), "time_to_goal": np.array([10.0, 30.0]),
                   "path_length": np.array([12.0, 0.0])}
    out = bench.relative_to_human(per_episode, scenarios, contact_distance=0.525)
    # human 0 came within 0.5 m of track 4 (< 0.525 m), human 1 never within 1.5 m
    assert out["human_contacts"]["k"] == 1 and out["human_contacts"]["n"] == 2
    assert out["human_contacts"]["contact_distance"] == 0.525
    assert out["time"] == 1.0 and out["n"] == 1
    # episode 0 (its human close to someone) succeeded, episode 1 (clear) did not
    assert (out["success_human_close"]["k"], out["success_human_close"]["n"]) == (1, 1)
    assert (out["success_human_clear"]["k"], out["success_human_clear"]["n"]) == (0, 1)
    none = bench.relative_to_human(per_episode, SimpleNamespace(
        reference_time=scenarios.reference_time,
        reference_path_length=scenarios.reference_path_length, reference_nearest=None),
        contact_distance=0.525)
    assert "human_contacts" not in none
