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
