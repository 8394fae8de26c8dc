"""benchmarks.crowd_realism: the encounter statistic on hand-made tracks with known minimum
distances, the KS statistic, and the calibrated crowd preset (configs/crowd_calibrated.toml)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks import crowd_realism as cr
from shine_sim import social_force as sf

ROOT = Path(__file__).resolve().parents[1]


def _tracks():
    """Frames 0..10 at 0.4 s. 0 walks +x on y = 0 at 1 m per frame, 1 walks -x on y = 1 (they
    are level at frame 5: 1.0 m); 2 stands 5 m away (beyond the 3 m radius); 3 would touch 0 at
    frame 2 but is present only from frame 6 on (then nearest at frame 6: sqrt(2^2 + 0.5^2)); 4
    walks beside 0 at 0.6 m on frames 0-3."""
    t = np.arange(11.0)
    pos = np.zeros((11, 5, 2))
    pos[:, 0] = np.stack([t, 0 * t], -1)
    pos[:, 1] = np.stack([10.0 - t, 1.0 + 0 * t], -1)
    pos[:, 2] = [5.0, 6.0]  # 5 m above 0 when 0 passes x = 5
    pos[:, 3] = [4.0, 0.5]
    pos[:, 4] = np.stack([t, 0.6 + 0 * t], -1)
    present = np.ones((11, 5), bool)
    present[:6, 3] = False
    present[4:, 4] = False
    return pos, present


def test_encounter_minimum_distances_known():
    pos, present = _tracks()
    enc = cr.encounters(pos, present, radius=3.0, dt=0.4)
    got = sorted(np.round(enc["distance"], 6).tolist())
    # pairs under 3 m: (0,1) 1.0, (0,3) sqrt(4.25), (0,4) 0.6, (1,4) sqrt(6^2 + .4^2) > 3 out,
    # (1,3) at frame 6: (4,1)-(4,.5) = 0.5, (3,4) never together, (1,2) min at frame 5: 5 m out
    expected = sorted(np.round([1.0, np.sqrt(4.25), 0.6, 0.5], 6).tolist())
    assert got == expected
    by_distance = {round(float(d), 6): i for i, d in enumerate(enc["distance"])}
    head_on = by_distance[1.0]
    assert enc["cos"][head_on] == pytest.approx(-1.0) and enc["moving"][head_on]
    masks = cr.geometry_masks(enc)
    assert masks["head-on"][head_on] and masks["same direction"][by_distance[0.6]]
    assert not enc["moving"][by_distance[0.5]]  # 3 stands: neither head-on nor same direction
    np.testing.assert_allclose(sorted(cr.encounter_min_distances(pos, present, radius=0.8)),
                               [0.5, 0.6])


def test_walking_speeds_and_ks():
    pos, present = _tracks()
    speeds = cr.walking_speeds(pos, present, 0.4)
    assert len(speeds) == 10 + 10 + 10 + 4 + 3  # consecutive present frames per track
    np.testing.assert_allclose(np.sort(speeds)[-23:], 2.5)  # 1 m per 0.4 s
    a = np.array([0.1, 0.2, 0.3, 0.4])
    assert cr.ks_statistic(a, a) == 0.0
    assert cr.ks_statistic(a, a + 10.0) == 1.0
    assert cr.ks_statistic(a, np.array([0.25, 0.35])) == pytest.approx(0.5)


def test_calibrated_preset_loads_and_differs_from_default():
    from shine_cli.config import resolve_tree

    tree = resolve_tree(files=[ROOT / "configs" / "crowd_calibrated.toml"])
    assert tree.env.social_force == sf.SocialForceConfig.calibrated(dt=tree.env.control_dt)
    assert tree.env.social_force != sf.SocialForceConfig()
    for key, value in sf.CALIBRATED.items():
        assert getattr(tree.env.social_force, key) == value
    assert resolve_tree().env.social_force == sf.SocialForceConfig()  # the default is untouched


def test_batch_encounters_equal_the_pooled_per_episode_ones():
    pos, present = _tracks()
    pos2 = pos + np.array([0.0, 0.1])  # a second episode, shifted
    got = cr.batch_encounters(np.stack([pos, pos2]), np.stack([present, present]), dt=0.4)
    want = cr._pool([cr.encounters(p, present, dt=0.4) for p in (pos, pos2)])
    for k in want:
        np.testing.assert_allclose(got[k], want[k])
    np.testing.assert_allclose(cr.walking_speeds(np.stack([pos, pos2]), np.stack([present] * 2),
                                                 0.4),
                               np.concatenate([cr.walking_speeds(p, present, 0.4)
                                               for p in (pos, pos2)]))


def test_objective_includes_the_walking_speed():
    """The same encounters on both sides, but our crowd walks 0.5 m/s faster: the distance
    statistics are 0 and the objective is the walking speeds' KS statistic."""
    pos, present = _tracks()
    enc = cr.encounters(pos, present, dt=0.4)
    speeds = np.linspace(0.6, 1.4, 50)
    data = {"encounters": enc, "speeds": speeds}
    same = cr.compare({"encounters": enc, "speeds": speeds}, data)
    fast = cr.compare({"encounters": enc, "speeds": speeds + 0.5}, data)
    assert same["objective"] == 0.0 and fast["objective_distance"] == 0.0
    assert fast["objective"] == fast["ks_walking_speed"] > 0.5
    assert cr.objective(0.1, 0.2, 0.3) == 0.3 and "walking speed" in cr.OBJECTIVE


def test_best_point_file_round_trips_through_config(tmp_path, capsys):
    import json

    point = {"strength": 5.0, "range": 1.0, "anisotropy_lambda": 0.4, "speed_mean": 1.0,
             "speed_std": 0.15}
    row = {"objective": 0.1, "ks_distance": {"all": 0.05, "head-on": 0.1},
           "ks_walking_speed": 0.08}
    path = tmp_path / cr.BEST_FILE
    path.write_text(cr.best_toml(point, row))
    with pytest.raises(SystemExit) as stop:  # this script's own --config
        cr.main(["--config", str(path), "--print-config"])
    assert stop.value.code == 0
    tree = json.loads(capsys.readouterr().out)
    assert {k: tree["env"]["social_force"][k] for k in cr.GRID} == {
        k: point[k] for k in cr.GRID}
    assert {k: tree["layout"]["corridor"][k] for k in cr.SPEED_GRID} == {
        k: point[k] for k in cr.SPEED_GRID}
    from shine_cli.config import resolve_tree  # and `shine bench --config`'s path

    assert cr.point_of(resolve_tree(files=[path])) == point


def test_speed_override_reaches_the_scenario():
    """A point's --set assignments give the corridor generator its desired speeds."""
    from shine_cli.config import resolve_tree
    from shine_sim import env

    base = resolve_tree()
    point = {**cr.point_of(base), "speed_mean": 0.9, "speed_std": 0.0}
    assert "layout.corridor.speed_mean=0.9" in cr.settings(point)
    tree = cr.point_tree(base, point)
    assert tree == resolve_tree(assignments=cr.settings(point))
    crowd = env.make_scenarios("corridor", 0, 2, 4, layout=tree.layout).crowd
    np.testing.assert_allclose(np.asarray(crowd.desired_speed), 0.9)
    assert base.layout.corridor.speed_mean == 1.4 and base.layout.corridor.speed_std > 0
    assert len(cr.grid_points()) == np.prod([len(v) for v in {**cr.GRID,
                                                              **cr.SPEED_GRID}.values()])
    with pytest.raises(ValueError, match="unknown search field"):
        cr.settings({"speed": 1.0})


def test_search_preset_is_the_preset_file_over_the_tree():
    from shine_cli.config import resolve_tree

    base = resolve_tree(assignments=["layout.corridor.speed_mean=1.1"])
    # the file sets the Social Force part and the walking speed: both win over the tree's
    assert cr.point_of(cr.preset_tree(base)) == {**cr.point_of(base), **sf.CALIBRATED,
                                                 "speed_mean": 1.2, "speed_std": 0.26}
