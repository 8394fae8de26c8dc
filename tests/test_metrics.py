"""shine_sim.evaluation.episode_metrics, stats and reports (and their re-export
shine_sim.evaluation.metrics): per-episode metrics on constructed trajectories, passing behaviour,
intervals, aggregation.

Trajectories are built here with a local flax dataclass of shine_sim.env.Trajectory's fields (duck
typing: the metrics never import shine_sim.env).
"""

from __future__ import annotations

import csv
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_sim.env import Trajectory
from shine_sim.evaluation import episode_metrics as EM
from shine_sim.evaluation import metrics
from shine_sim.evaluation import reports as R
from shine_sim.evaluation import stats as S

DT = 0.05
T, P = 200, 3  # one shape for all tests: each jit compiles once (compiles dominate)
episode = jax.jit(EM.episode_metrics, static_argnames=("dt", "config"))
passing = jax.jit(EM.passing, static_argnames="config")


Traj = Trajectory  # the env's record: metrics read exactly its fields


def make_traj(xy, psi, vel, peds=None, ped_vel=None, mask=None, end_step=None, reached=True,
              collided=False, timed_out=False, terminal_active=True, command=None):
    """A Trajectory from numpy arrays; active marks rows 0..end_step (terminal row optional)."""
    xy = np.asarray(xy, np.float32)
    t1 = xy.shape[0]
    if peds is None:
        peds = np.full((t1, P, 2), 100.0, np.float32)
    peds = np.asarray(peds, np.float32)
    p = peds.shape[1]
    if ped_vel is None:
        ped_vel = np.zeros_like(peds)
    if mask is None:
        mask = np.ones(p, bool)
    end = t1 - 1 if end_step is None else end_step
    rows = np.arange(t1)
    active = rows <= end if terminal_active else rows < max(end, 1)
    vel = np.asarray(vel, np.float32)
    if command is None:
        command = vel[1:]
    return Traj(
        robot_pose=jnp.asarray(np.concatenate([xy, np.asarray(psi, np.float32)[:, None]], 1)),
        robot_velocity=jnp.asarray(vel), command=jnp.asarray(command, jnp.float32),
        pedestrian_positions=jnp.asarray(peds), pedestrian_velocities=jnp.asarray(ped_vel,
                                                                                  jnp.float32),
        pedestrian_mask=jnp.asarray(mask), goal=jnp.asarray([25.0, 0.0]),
        active=jnp.asarray(active), reached_goal=jnp.asarray(reached),
        collided=jnp.asarray(collided), timed_out=jnp.asarray(timed_out),
        end_step=jnp.asarray(end, jnp.int32), selected_h=jnp.zeros((t1 - 1, p)),
        has_class=jnp.zeros(t1 - 1, bool), class_changed=jnp.zeros(t1 - 1, bool),
        class_lost=jnp.zeros(t1 - 1, bool), fallback=jnp.zeros(t1 - 1, bool),
        n_classes=jnp.zeros(t1 - 1, jnp.int32), differs_from_len=jnp.zeros(t1 - 1, bool))


def straight(t=T, v=1.5, **kw):
    k = np.arange(t + 1)
    xy = np.stack([v * DT * k, np.zeros(t + 1)], 1)
    vel = np.tile([v, 0.0], (t + 1, 1))
    return make_traj(xy, np.zeros(t + 1), vel, **kw)


def as_float(out):
    return {k: float(v) for k, v in out.items()}


def test_straight_constant_speed():
    out = as_float(episode(straight(), DT))
    assert out["path_length"] == pytest.approx(15.0, rel=1e-5)
    assert out["time_to_goal"] == pytest.approx(10.0)
    assert out["avg_speed"] == pytest.approx(1.5, rel=1e-5)
    for key in ("path_irregularity", "avg_angular_velocity", "avg_acceleration", "avg_jerk"):
        assert out[key] == pytest.approx(0.0, abs=1e-5), key
    assert out["success"] == 1 and out["collision"] == 0 and out["timeout"] == 0
    assert out["n_encounters"] == 0


def test_circle_irregularity_and_omega():
    r, v, t = 1.0, 1.0, T  # 10 s: more than a full turn; the logged heading wraps at pi
    psi = v / r * DT * np.arange(t + 1)
    xy = np.stack([r * np.sin(psi), r * (1 - np.cos(psi))], 1)
    vel = np.tile([v, v / r], (t + 1, 1))
    wrapped = np.arctan2(np.sin(psi), np.cos(psi))
    out = as_float(episode(make_traj(xy, wrapped, vel), DT))
    assert out["path_irregularity"] == pytest.approx(1 / r, rel=1e-3)
    assert out["avg_angular_velocity"] == pytest.approx(v / r, rel=1e-5)
    assert out["path_length"] == pytest.approx(v * t * DT, rel=1e-3)
    assert out["avg_jerk"] == pytest.approx(0.0, abs=1e-4)


def test_acceleration_and_jerk_from_measured_speed_and_commands():
    t = T
    k = np.arange(t + 1)
    v = 0.1 * DT * k  # constant acceleration 0.1 m/s^2
    xy = np.stack([np.cumsum(np.r_[0.0, v[:-1]]) * DT, np.zeros(t + 1)], 1)
    vel = np.stack([v, np.zeros(t + 1)], 1)
    cmd = np.tile([1.0, 0.2], (t, 1))  # constant commands: zero command acceleration
    traj = make_traj(xy, np.zeros(t + 1), vel, command=cmd)
    out = as_float(episode(traj, DT))
    assert out["avg_acceleration"] == pytest.approx(0.1, rel=1e-3)
    assert out["avg_jerk"] == pytest.approx(0.0, abs=1e-3)
    cfg = EM.MetricsConfig(motion_source="command")
    out_cmd = as_float(episode(traj, DT, cfg))
    assert out_cmd["avg_acceleration"] == pytest.approx(0.0, abs=1e-6)
    assert out_cmd["avg_angular_velocity"] == pytest.approx(0.2, rel=1e-6)
    with pytest.raises(ValueError):
        EM.MetricsConfig(motion_source="imu")


def crossing(before: bool, t=T):
    """Robot along y = 0 toward -x at 1 m/s from x = 10; a pedestrian walks +y at x = 5.

    before: it is at y = -1 when the robot reaches x = 5 (the robot crosses ahead, then is on its
    left at the closest approach); else at y = +1 (the robot crosses behind, on its right).
    Extra pedestrians: one too far away (never an encounter), one masked.
    """
    time = DT * np.arange(t + 1)
    xy = np.stack([10.0 - time, np.zeros(t + 1)], 1)
    vel = np.tile([1.0, 0.0], (t + 1, 1))
    c = -1.0 if before else 1.0
    ped = np.stack([np.full(t + 1, 5.0), c + (time - 5.0)], 1)
    far = np.stack([np.full(t + 1, 5.0), np.full(t + 1, 4.0)], 1)
    masked = xy + np.array([0.0, 0.5])
    peds = np.stack([ped, far, masked], 1)
    ped_vel = np.zeros_like(peds)
    ped_vel[:, 0] = [0.0, 1.0]
    return make_traj(xy, np.full(t + 1, np.pi), vel, peds, ped_vel,
                     mask=np.array([True, True, False]))


def test_passing_left_before_and_mirrored_right_after():
    a = passing(crossing(before=True))
    assert np.asarray(a["encountered"]).tolist() == [True, False, False]
    assert bool(a["left"][0]) and bool(a["before"][0])
    assert not bool(a["right"][0]) and not bool(a["after"][0])
    b = passing(crossing(before=False))
    assert bool(b["right"][0]) and bool(b["after"][0])
    assert not bool(b["left"][0]) and not bool(b["before"][0])
    out = as_float(episode(crossing(before=True), DT))
    assert (out["n_encounters"], out["n_left"], out["n_before"]) == (1, 1, 1)
    assert (out["n_right"], out["n_after"]) == (0, 0)


@pytest.mark.parametrize("before", [True, False])
def test_path_passing_matches_episode_passing(before):
    """Sampled paths (headings and velocities from differences) classify like the episode."""
    traj = crossing(before=before)
    want = passing(traj)
    got = EM.path_passing(jnp.asarray(traj.robot_pose[:, :2]),
                         jnp.swapaxes(jnp.asarray(traj.pedestrian_positions), 0, 1),
                         jnp.asarray(traj.pedestrian_mask), DT)
    for key in EM.PASSING_KEYS + ("encountered",):
        assert np.asarray(got[key]).tolist() == np.asarray(want[key]).tolist(), key


def test_passing_head_on_side_and_static_pedestrian():
    """Head-on: the robot (+x) passes a pedestrian walking -x at y = +0.8 -> on its left."""
    t = T
    time = DT * np.arange(t + 1)
    xy = np.stack([1.5 * time, np.zeros(t + 1)], 1)
    vel = np.tile([1.5, 0.0], (t + 1, 1))
    walker = np.stack([9.0 - 1.2 * time, np.full(t + 1, 0.8)], 1)
    static = np.tile([4.0, -0.8], (t + 1, 1))
    behind = walker - np.array([23.0, 0.0])  # far behind the robot, walking away: no encounter
    peds = np.stack([walker, static, behind], 1)
    ped_vel = np.zeros_like(peds)
    ped_vel[:, 0] = ped_vel[:, 2] = [-1.2, 0.0]
    res = passing(make_traj(xy, np.zeros(t + 1), vel, peds, ped_vel))
    assert np.asarray(res["encountered"]).tolist() == [True, True, False]
    # walker faces -x, its left is -y where the robot is; the static one at y = -0.8 is taken
    # to face the robot (-x), so the robot at +0.8 relative is on its right.
    assert np.asarray(res["left"]).tolist() == [True, False, False]


@pytest.mark.parametrize("terminal_active", [True, False])
def test_inactive_rows_after_the_end_are_ignored(terminal_active):
    t, end = T, T // 2
    ref = as_float(episode(straight(v=1.5, end_step=end, terminal_active=terminal_active), DT))
    traj = straight(t=t, end_step=end, terminal_active=terminal_active)
    garbage = np.asarray(traj.robot_pose).copy()
    garbage[end + 1:] = [[np.nan, 1e6, 3.0]]
    vel = np.asarray(traj.robot_velocity).copy()
    vel[end + 1:] = np.nan
    peds = np.full((t + 1, P, 2), 100.0, np.float32)
    peds[end + 1:] = 0.0  # "near" the robot only in the ignored rows
    traj = traj.replace(robot_pose=jnp.asarray(garbage), robot_velocity=jnp.asarray(vel),
                        pedestrian_positions=jnp.asarray(peds))
    out = as_float(episode(traj, DT))
    for key, value in ref.items():
        assert out[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    assert out["path_length"] == pytest.approx(7.5, rel=1e-5)
    assert out["time_to_goal"] == pytest.approx(5.0)


def test_no_nan_for_collision_at_step_one_or_no_motion():
    t = T
    hit = straight(t=t, v=0.0, end_step=1, reached=False, collided=True)
    out = as_float(episode(hit, DT))
    assert all(math.isfinite(v) for v in out.values())
    assert out["collision"] == 1 and out["success"] == 0 and out["timeout"] == 0
    assert out["path_irregularity"] == 0.0 and out["avg_speed"] == 0.0
    assert out["avg_jerk"] == 0.0
    # never moves but turns on the spot: irregularity defined as 0
    spin = make_traj(np.zeros((t + 1, 2)), 0.5 * np.arange(t + 1), np.tile([0.0, 0.5], (t + 1, 1)),
                     reached=False, timed_out=True)
    out = as_float(episode(spin, DT))
    assert all(math.isfinite(v) for v in out.values())
    assert out["path_irregularity"] == 0.0 and out["timeout"] == 1
    # collision at step 0 (end_step 0): a single row
    zero = straight(t=t, end_step=0, reached=False, collided=True)
    out = as_float(episode(zero, DT))
    assert all(math.isfinite(v) for v in out.values()) and out["time_to_goal"] == 0.0


def test_batch_matches_single_episodes():
    trajs = [straight(), straight(end_step=10, reached=False, collided=True), crossing(True)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *trajs)
    out = EM.batch_metrics(batch, DT)
    assert set(out) == set(EM.EPISODE_KEYS)
    for e, traj in enumerate(trajs):
        single = as_float(episode(traj, DT))
        for key in EM.EPISODE_KEYS:
            assert float(out[key][e]) == pytest.approx(single[key], rel=1e-5, abs=1e-6), key


# ------------------------------------------------------------------------------ aggregation


def fake_episodes(n, success_p, scale, rng, n_enc=3):
    success = rng.random(n) < success_p
    collision = ~success & (rng.random(n) < 0.7)
    per = {"success": success, "collision": collision, "timeout": ~success & ~collision}
    for i, key in enumerate(R.MOTION_METRICS):
        per[key] = scale * (1.0 + i) * (1.0 + 0.05 * rng.standard_normal(n))
    per["n_encounters"] = np.full(n, n_enc)
    per["n_left"] = rng.integers(0, n_enc + 1, n)
    per["n_right"] = n_enc - per["n_left"]
    per["n_before"] = rng.integers(0, n_enc + 1, n)
    per["n_after"] = n_enc - per["n_before"]
    return per


def test_paired_difference_interval():
    d, (lo, hi) = S.paired_difference_interval(36, 12, 2, 0)
    assert d == pytest.approx(0.2) and lo < d < hi
    assert (lo, hi) == pytest.approx((0.0569, 0.3404), abs=1e-4)  # a regression value
    # swapping the two rates mirrors the interval
    d2, (lo2, hi2) = S.paired_difference_interval(36, 2, 12, 0)
    assert (d2, lo2, hi2) == pytest.approx((-d, -hi, -lo))
    # all concordant: symmetric about 0, as wide as the Wilson interval's distance from 1
    d, (lo, hi) = S.paired_difference_interval(100, 0, 0, 0)
    w = S.wilson_interval(100, 100)[0]
    assert d == 0.0 and (lo, hi) == pytest.approx((w - 1, 1 - w))
    assert S.paired_difference_interval(479, 4, 0, 0)[1][0] < 0 < 0.008  # McNemar p 0.125
    assert S.paired_difference_interval(60, 30, 2, 8)[1][0] > 0
    lo, hi = S.paired_difference_interval(0, 20, 0, 0)[1]
    assert -1 <= lo and hi == 1.0
    assert all(math.isnan(x) for x in S.paired_difference_interval(0, 0, 0, 0)[1])


def test_intervals():
    assert S.wilson_interval(0, 10)[0] == 0.0
    lo, hi = S.wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert all(math.isnan(x) for x in S.wilson_interval(0, 0))
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 3, 5, 10, 49, 200):
        assert S.t_quantile(0.975, df) == pytest.approx(stats.t.ppf(0.975, df), rel=2e-3)
    mean, (lo, hi) = S.mean_interval(np.array([1.0, 2.0, 3.0]))
    assert mean == 2.0 and hi - mean == pytest.approx(stats.t.ppf(0.975, 2) / math.sqrt(3))
    assert math.isnan(S.mean_interval(np.array([1.0]))[1][0])


def test_summarize_and_table2_relative():
    rng = np.random.default_rng(0)
    results = {"social_force": R.summarize(fake_episodes(50, 0.7, 1.0, rng)),
               "shine": R.summarize(fake_episodes(50, 0.95, 0.8, rng))}
    s = results["shine"]
    assert s["n_episodes"] == 50
    assert s["mean"]["success_rate"] + s["mean"]["collision_rate"] + s["mean"]["timeout_rate"] \
        == pytest.approx(1.0)
    lo, hi = s["ci95"]["path_length"]
    assert lo < s["mean"]["path_length"] < hi
    assert s["n"]["path_length"] == s["n_success"]
    assert sum(s["passing"][k] for k in ("left", "right")) == pytest.approx(1.0)
    tab = R.table2(results)
    for metric in R.TABLE_METRICS:
        ref = tab["social_force"]["relative"][metric]
        if metric in R.RATE_METRICS:
            assert ref == results["social_force"]["mean"][metric]
            assert tab["shine"]["relative"][metric] == s["mean"][metric]
        else:
            assert ref == pytest.approx(1.0)
            assert tab["shine"]["relative"][metric] == pytest.approx(0.8, rel=0.05)


def test_summarize_motion_over_success_or_all():
    per = {"success": np.array([True, False]), "collision": np.array([False, True]),
           "timeout": np.array([False, False]), "n_encounters": np.zeros(2, int)}
    for key in R.MOTION_METRICS:
        per[key] = np.array([1.0, 3.0])
    for key in EM.PASSING_KEYS:
        per[f"n_{key}"] = np.zeros(2, int)
    a = R.summarize(per)
    b = R.summarize(per, motion_over="all")
    assert a["mean"]["path_length"] == 1.0 and b["mean"]["path_length"] == 2.0
    assert a["mean"]["time_to_goal"] == b["mean"]["time_to_goal"] == 1.0  # successes only
    assert math.isnan(a["passing"]["left"])
    with pytest.raises(ValueError):
        R.summarize(per, motion_over="some")


REQUIRED_KEYS = {"success_rate", "collision_rate", "timeout_rate", "path_length", "time_to_goal",
                 "avg_speed", "path_irregularity", "avg_angular_velocity", "avg_acceleration",
                 "avg_jerk", "passing", "ci95", "relative", "n_episodes", "guidance", "contacts"}


def result_doc():
    rng = np.random.default_rng(1)
    summaries = {name: R.summarize(fake_episodes(20, p, s, rng))
                 for name, p, s in (("social_force", 0.7, 1.0), ("lmpcc", 0.9, 0.9),
                                    ("gmpcc", 0.9, 0.85), ("shine", 0.95, 0.8))}
    summaries["never"] = R.summarize(fake_episodes(5, 0.0, 1.0, rng))  # no success: nulls
    for name in ("gmpcc", "shine"):
        summaries[name]["guidance"] = R.summarize_guidance(fake_guidance(20, rng))
    return R.results_json(summaries)


def fake_guidance(n, rng):
    """Per-episode guidance counts of n episodes (consistent: parts <= wholes)."""
    replans = rng.integers(50, 300, n)
    with_class = replans - rng.integers(0, 10, n)
    return {"n_replans": replans, "n_classes_total": replans * rng.integers(1, 4, n),
            "n_multi_class": replans // 2, "n_with_class": with_class,
            "n_differs_from_len": with_class // 4, "n_differs_from_straight": with_class // 3,
            "n_class_changes": rng.integers(0, 4, n), "n_class_lost": replans // 10}


def test_results_json_structure(tmp_path):
    doc = result_doc()
    assert set(doc) == {"planners"}
    for name, entry in doc["planners"].items():
        assert set(entry) == REQUIRED_KEYS, name
        assert set(entry["passing"]) == {"left", "right", "before", "after"}
        assert isinstance(entry["n_episodes"], int)
        assert all(len(v) == 2 for v in entry["ci95"].values())
        assert set(R.TABLE_METRICS) <= set(entry["ci95"]) and set(entry["relative"]) == set(
            R.TABLE_METRICS)
    assert doc["planners"]["social_force"]["relative"]["avg_jerk"] == pytest.approx(1.0)
    assert doc["planners"]["never"]["path_length"] is None
    assert doc["planners"]["lmpcc"]["guidance"] is None  # no guidance: null
    guide = doc["planners"]["shine"]["guidance"]
    assert set(R.GUIDANCE_KEYS) <= set(guide) and set(guide["ci95"]) == set(R.GUIDANCE_KEYS)
    assert all(isinstance(v, list) and len(v) == 2 for v in guide["ci95"].values())
    path = R.write_json(doc, tmp_path / "out" / "table2.json")
    assert json.loads(open(path).read()) == doc
    assert os.listdir(tmp_path / "out") == ["table2.json"]  # no temp file left


def test_csv_and_markdown(tmp_path):
    doc = result_doc()
    path = R.to_csv(doc, tmp_path / "table2.csv")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert [r["planner"] for r in rows] == list(doc["planners"])
    assert float(rows[0]["relative_path_length"]) == pytest.approx(1.0)
    assert "passing_left_ci95_lo" in rows[0] and rows[-1]["path_length"] == ""
    text = R.markdown_tables(doc, tmp_path / "tables.md")
    assert (tmp_path / "tables.md").read_text() == text
    assert "Table II" in text and "Table III" in text
    assert "DRL (paper)" in text and "SHINE (ours, n=20)" in text and "0.814" in text
    assert "Guidance-MPCC (paper)" in text and "0.671" in text
    table2_header = text.splitlines()[2]
    assert table2_header.count("|") == len(table2_header.split("|")) - 1
    assert "Guidance classes in the closed loop" in text
    guide_rows = [line for line in text.splitlines() if "classes per replan" in line
                  or line.startswith(("| Guidance-MPCC (ours", "| SHINE (ours")) and
                  line.count("|") == len(R.GUIDANCE_KEYS) + 3]
    assert len(guide_rows) == 3  # header, Guidance-MPCC, SHINE (LMPCC: no guidance, no row)
    assert "guidance_differs_from_len_share_ci95_hi" in rows[0]
    assert rows[0]["guidance_classes_per_replan"] == ""  # social_force: no guidance
    shine = next(r for r in rows if r["planner"] == "shine")
    assert float(shine["guidance_differs_from_len_share"]) == pytest.approx(
        doc["planners"]["shine"]["guidance"]["differs_from_len_share"])


def test_mcnemar_exact_values():
    assert S.mcnemar_p(0, 0) == 1.0
    assert S.mcnemar_p(3, 3) == 1.0
    assert S.mcnemar_p(0, 6) == pytest.approx(2 / 64)  # 2 * 0.5**6
    assert S.mcnemar_p(1, 9) == pytest.approx(2 * 11 / 1024)
    assert S.mcnemar_p(9, 1) == S.mcnemar_p(1, 9)
    # beyond 1,023 discordant pairs 2.0 ** n overflows a float: large paired runs (GPU batches)
    assert S.mcnemar_p(700, 700) == 1.0
    assert 0.0 <= S.mcnemar_p(900, 1100) < 1e-5


def test_paired_outcomes_and_episode_rows(tmp_path):
    ep = lambda s, c: {**{k: np.zeros(4) for k in EM.EPISODE_KEYS},
                       "success": np.array(s, bool), "collision": np.array(c, bool),
                       "timeout": ~np.array(s, bool) & ~np.array(c, bool),
                       "n_encounters": np.array([2, 0, 1, 3])}
    per = {"lmpcc": ep([1, 0, 1, 0], [0, 1, 0, 0]), "shine": ep([1, 1, 0, 1], [0, 0, 1, 0])}
    out = S.paired_outcomes(per, "shine")
    assert out == {"lmpcc": {"both": 1, "only_shine": 2, "only_other": 1, "neither": 0,
                             "mcnemar_p": 1.0}}
    assert S.paired_outcomes(per, "gmpcc") == {}
    with pytest.raises(ValueError, match="same episodes"):
        S.paired_outcomes({**per, "x": ep([1], [0])}, "shine")
    path = R.episodes_csv(per, tmp_path / "episodes.csv")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and rows[0]["planner"] == "lmpcc" and rows[4]["planner"] == "shine"
    assert [r["outcome"] for r in rows[:4]] == ["success", "collision", "success", "timeout"]
    assert [int(r["n_encounters"]) for r in rows[4:]] == [2, 0, 1, 3]
    assert [r["episode"] for r in rows[4:]] == ["0", "1", "2", "3"]
    doc = {**result_doc(), "paired": {"target": "shine", "outcomes": out}}
    text = R.markdown_tables(doc)
    assert "Paired success" in text and "| LMPCC | 1 | 2 | 1 | 0 | 1 |" in text


# ------------------------------------------------------------------------------ guidance


def test_guidance_counts_ignore_steps_after_the_end():
    """Hand-made per-step arrays: 5 replans of 8 steps (steps 5..7 after the end hold values
    that must not count)."""
    replan = np.array([1, 1, 1, 1, 1, 0, 0, 0], bool)
    out = EM.guidance_counts(
        replan=replan, n_classes=np.array([1, 3, 2, 0, 2, 4, 4, 4]),
        has_class=np.array([1, 1, 1, 0, 1, 1, 1, 1], bool),
        differs_from_len=np.array([0, 1, 0, 1, 1, 1, 1, 1], bool),  # step 3: no class
        differs_from_straight=np.array([1, 1, 0, 0, 0, 1, 1, 1], bool),
        class_changed=np.array([0, 1, 0, 0, 1, 1, 1, 1], bool),
        class_lost=np.array([0, 0, 1, 0, 0, 1, 1, 1], bool))
    assert {k: int(v) for k, v in out.items()} == {
        "n_replans": 5, "n_classes_total": 8, "n_multi_class": 3, "n_with_class": 4,
        "n_differs_from_len": 2, "n_differs_from_straight": 2, "n_class_changes": 2,
        "n_class_lost": 1}
    s = R.summarize_guidance({k: np.asarray(v)[None] for k, v in out.items()})
    assert s["classes_per_replan"] == pytest.approx(8 / 5)
    assert s["multi_class_share"] == pytest.approx(3 / 5)
    assert s["differs_from_len_share"] == pytest.approx(2 / 4)
    assert s["differs_from_straight_share"] == pytest.approx(2 / 4)
    assert s["class_changes_per_episode"] == 2.0
    assert s["class_lost_share"] == pytest.approx(1 / 5)
    assert (s["n_episodes"], s["n_replans"], s["n_replans_with_class"]) == (1, 5, 4)
    assert all(math.isnan(lo) and math.isnan(hi) for lo, hi in s["ci95"].values())  # E = 1


def test_episode_guidance_from_a_trajectory_and_batch():
    """Replans are the episode's transitions (end_step 3: steps 0..2); the straight class is
    H = 0 for every pedestrian."""
    base = straight(end_step=3)
    t = base.has_class.shape[0]
    h = np.zeros((t, P), np.float32)
    h[1, 2] = -1.0
    h[5:] = 1.0  # after the end
    traj = base.replace(n_classes=jnp.full(t, 2, jnp.int32), has_class=jnp.ones(t, bool),
                        selected_h=jnp.asarray(h), class_changed=jnp.ones(t, bool),
                        class_lost=jnp.asarray(np.arange(t) == 1),
                        differs_from_len=jnp.asarray(np.arange(t) % 2 == 0))
    want = {"n_replans": 3, "n_classes_total": 6, "n_multi_class": 3, "n_with_class": 3,
            "n_differs_from_len": 2, "n_differs_from_straight": 1, "n_class_changes": 3,
            "n_class_lost": 1}
    assert {k: int(v) for k, v in EM.episode_guidance(traj).items()} == want
    batch = EM.batch_guidance(jax.tree.map(lambda *x: jnp.stack(x), traj, straight()))
    assert {k: int(v[0]) for k, v in batch.items()} == want
    assert int(batch["n_replans"][1]) == T and int(batch["n_with_class"][1]) == 0


def test_ratio_interval_is_clustered_by_episode():
    """Pooled ratio with the linearised standard error over episodes (hand-computed)."""
    num, den = np.array([1.0, 3.0, 0.0, 4.0]), np.array([2.0, 4.0, 2.0, 4.0])
    ratio, (lo, hi) = S.ratio_interval(num, den)
    assert ratio == pytest.approx(8 / 12)
    resid = num - ratio * den
    se = math.sqrt(np.sum(resid ** 2) / (4 * 3)) / 3.0
    assert hi - ratio == pytest.approx(S.t_quantile(0.975, 3) * se)
    assert ratio - lo == pytest.approx(hi - ratio)
    same, (lo, hi) = S.ratio_interval(np.array([1.0, 2.0]), np.array([2.0, 4.0]))
    assert same == lo == hi == 0.5  # every episode has the same share
    assert math.isnan(S.ratio_interval(np.zeros(3), np.zeros(3))[0])  # no replan with a class
    # Shares are clipped to [0, 1]; an empty denominator gives NaN, null in JSON.
    per = {k: np.array([0, 0]) for k in EM.GUIDANCE_EPISODE_KEYS}
    per.update(n_replans=np.array([10, 10]), n_multi_class=np.array([0, 10]),
               n_classes_total=np.array([10, 30]))
    s = R.summarize_guidance(per)
    assert s["multi_class_share"] == 0.5 and s["ci95"]["multi_class_share"] == (0.0, 1.0)
    assert math.isnan(s["differs_from_len_share"])
    assert R.json_safe(s)["differs_from_len_share"] is None


def test_metrics_reexports_the_split_modules():
    """`shine_sim.evaluation.metrics.X` is the same object as X in its own module, for every public
    name."""
    for name in metrics.__all__:
        home = next(m for m in (EM, R, S) if hasattr(m, name))
        assert getattr(metrics, name) is getattr(home, name), name
    assert metrics.MetricsConfig is EM.MetricsConfig
