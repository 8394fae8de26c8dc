"""Fuzzing the planner step (benchmarks.fuzz): random and degenerate observations (NaN / inf
anywhere, overlapping pedestrians, the robot inside one, goals behind or at the robot, speeds of
1e3, 10 km coordinates) never give a non-finite or out-of-limit command, and every bad robot
state is flagged with the brake while bad pedestrian entries are dropped.

CI subset (about a minute on 2 CPU cores, -n 0): lmpcc 1,000 scenes (the issue's subset; the
cheapest kind), gmpcc and shine 240 scenes each with a guidance budget of 16 samples (their
compile time dominates), 2 steps per scene (the state carried), the export's Kalman
prediction. The full size (10,000 scenes, every kind, the default budget) is the benchmark's
GPU run; test_fuzz_full is the CPU version of it (slow).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import fuzz

SUBSET = {"lmpcc": 1000, "gmpcc": 240, "shine": 240}
SAMPLES = 16  # guidance budget of the CI subset (the default is 64)


def _fields(obs, i):
    return {f: obs[f][i] for f in fuzz.FIELDS}


def test_generator_covers_every_kind_and_is_seeded():
    n = 3 * len(fuzz.SCENE_KINDS)
    obs, kinds = fuzz.generate(n, seed=3)
    assert set(kinds) == set(fuzz.SCENE_KINDS)
    assert obs["pedestrian_positions"].shape == (n, fuzz.P, 2)
    assert obs["pedestrian_mask"].dtype == bool and obs["robot_pose"].dtype == np.float32
    again, _ = fuzz.generate(n, seed=3)
    prefix, _ = fuzz.generate(5, seed=3)
    other, _ = fuzz.generate(n, seed=4)
    for f in fuzz.FIELDS:
        np.testing.assert_array_equal(obs[f], again[f])
        np.testing.assert_array_equal(obs[f][:5], prefix[f])
    assert not np.array_equal(obs["robot_pose"], other["robot_pose"])

    invalid = fuzz.robot_invalid(obs)
    _, bad_ped = fuzz.drop_twin(obs)
    pos_ok = np.isfinite(obs["pedestrian_positions"]).all(-1)
    vel_ok = np.isfinite(obs["pedestrian_velocities"]).all(-1)
    mask = obs["pedestrian_mask"]
    for i, kind in enumerate(kinds):
        o = _fields(obs, i)
        present = np.flatnonzero(o["pedestrian_mask"])
        robot_finite = not invalid[i]
        if kind == "nonfinite_robot":
            assert invalid[i]
        elif kind != "nonfinite_anywhere":
            assert robot_finite, kind
        if kind in ("nonfinite_pedestrian", "far_10km_nonfinite_pedestrian"):
            assert bad_ped[i]
        elif kind == "nonfinite_masked":
            assert not bad_ped[i] and not (pos_ok[i] & vel_ok[i])[~mask[i]].all()
        elif kind != "nonfinite_anywhere":
            assert (pos_ok[i] & vel_ok[i]).all(), kind
        if kind == "overlapping":
            p = o["pedestrian_positions"][present]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1) + 1e9 * np.eye(len(p))
            assert len(p) >= 2 and d.min() < 0.5
        elif kind == "robot_in_pedestrian":
            d = np.linalg.norm(o["pedestrian_positions"][present] - o["robot_pose"][:2], axis=-1)
            assert d.min() < 0.3
        elif kind == "pedestrian_on_goal":
            d = np.linalg.norm(o["pedestrian_positions"][present] - o["goal"], axis=-1)
            assert d.min() < 0.15
        elif kind == "goal_behind":
            to_goal = o["goal"] - o["robot_pose"][:2]
            heading = np.array([np.cos(o["robot_pose"][2]), np.sin(o["robot_pose"][2])])
            assert to_goal @ heading <= 1e-4
        elif kind == "goal_at_robot":
            assert np.linalg.norm(o["goal"] - o["robot_pose"][:2]) <= 1e-5
        elif kind == "zero_speed":
            assert not o["robot_velocity"].any() and not o["pedestrian_velocities"].any()
        elif kind == "huge_speed":
            assert max(np.abs(o["robot_velocity"]).max(),
                       np.abs(o["pedestrian_velocities"]).max()) >= fuzz.HUGE
        elif kind == "reverse_speed":
            assert o["robot_velocity"][0] < 0
        elif kind.startswith("far_10km"):
            assert np.linalg.norm(o["robot_pose"][:2]) > 0.9 * fuzz.FAR
    counts = [int(mask[kinds == "crowd"].sum(-1).min()), int(mask.sum(-1).max())]
    assert counts[1] == fuzz.P and 0 <= counts[0] <= fuzz.P


def test_drop_twin():
    obs, _ = fuzz.generate(2, seed=0)
    obs["pedestrian_mask"][:] = True
    obs["pedestrian_positions"][0, 1, 0] = np.nan
    obs["pedestrian_velocities"][0, 2, 1] = np.inf
    obs["pedestrian_mask"][1, 3] = False
    obs["pedestrian_positions"][1, 3] = -np.inf  # untracked: nothing to drop
    twin, bad = fuzz.drop_twin(obs, "zero")
    assert bad.tolist() == [True, False]
    assert twin["pedestrian_mask"][0].tolist() == [s != 1 for s in range(fuzz.P)]
    np.testing.assert_array_equal(twin["pedestrian_velocities"][0, 2], 0.0)
    np.testing.assert_array_equal(twin["pedestrian_positions"][0, 1], 0.0)
    literal, _ = fuzz.drop_twin(obs, "drop")
    assert literal["pedestrian_mask"][0].tolist() == [s not in (1, 2) for s in range(fuzz.P)]


def _assert_clean(kind, n, steps, samples, prediction="kalman", seed=0):
    obs, kinds = fuzz.generate(n, seed)
    planner = fuzz.build(kind, prediction, samples)
    _, has_bad = fuzz.drop_twin(obs)
    result = fuzz.evaluate(planner, obs, kinds, steps, chunk=n + int(has_bad.sum()))
    rows = fuzz.summarize(obs, kinds, result, seed)
    failing = {k: r["examples"][:1] for k, r in rows.items() if r["failing"] and k != "all"}
    total = rows["all"]
    assert total["nonfinite_commands"] == 0, failing
    assert total["out_of_limit_commands"] == 0, failing
    assert total["contract_violations_total"] == 0, (total["contract_violations"], failing)
    assert total["failing"] == 0, failing
    # The flags where they must be (the checks above compare them scene by scene).
    # (Shares over steps: a robot whose only bad entry was its velocity is valid again after
    # one step, since the simulated velocity is then its command.)
    bad = rows["nonfinite_robot"]
    assert bad["invalid_input_share"] >= 1 / steps and bad["fallback_share"] >= 1 / steps
    for k in ("crowd", "nonfinite_pedestrian", "nonfinite_masked", "far_10km"):
        assert rows[k]["invalid_input_share"] == 0.0, k
    assert rows["huge_speed"]["brake_above_v_max"] > 0  # v0 = 1e3 brakes from there
    commands = result["commands"]
    m = planner.config.mpc
    assert (commands[..., 0] >= m.v_min).all() and (np.abs(commands[..., 1]) <= m.w_max).all()


@pytest.mark.parametrize("kind", ["lmpcc", "gmpcc", "shine"])
def test_fuzz_subset(kind):
    """SUBSET[kind] scenes, 2 steps each, through the exported kind's step (vmapped, jitted)."""
    _assert_clean(kind, SUBSET[kind], steps=2, samples=None if kind == "lmpcc" else SAMPLES)


@pytest.mark.slow
@pytest.mark.parametrize("prediction", ["kalman", "observed"])
@pytest.mark.parametrize("kind", ["lmpcc", "gmpcc", "shine"])
def test_fuzz_full(kind, prediction):
    """2,000 scenes of 3 steps at the default guidance budget (minutes per case on a CPU)."""
    _assert_clean(kind, 2000, steps=3, samples=None, prediction=prediction, seed=1)


def test_nonfinite_velocity_counts_as_zero_under_observed_prediction():
    """The documented rule: a tracked pedestrian with a finite position and a non-finite
    velocity stays an obstacle, standing still (prediction="observed"); the planner does not
    drop a pedestrian whose position it knows."""
    from shine_jax.planner import Observation

    planner = fuzz.build("lmpcc", "observed", unguided_backup=False)
    step = jax.jit(planner.step)
    z = jnp.zeros((fuzz.P, 2), jnp.float32)
    seen = Observation(robot_pose=jnp.array([0.0, 0.0, 0.0]),
                       robot_velocity=jnp.array([1.0, 0.0]), goal=jnp.array([10.0, 0.0]),
                       pedestrian_positions=z.at[0].set(jnp.array([1.5, 0.1])),
                       pedestrian_velocities=z.at[0].set(jnp.array([jnp.nan, 0.0])),
                       pedestrian_mask=jnp.arange(fuzz.P) == 0)
    still = seen.replace(pedestrian_velocities=z)
    a = step(planner.init(seen), seen)[0]
    b = step(planner.init(still), still)[0]
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
