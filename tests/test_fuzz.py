"""Fuzzing the planner step (benchmarks.fuzz): random and degenerate observations (NaN / inf
anywhere, overlapping pedestrians, the robot inside one, goals behind or at the robot, speeds of
1e3, 10 km coordinates) in 0, 12 and 64 pedestrian slots never give a non-finite or out-of-limit
command, every bad robot state is flagged with the brake while bad pedestrian entries are
dropped, and the exported step (export.write_artifact, runtime.load) does the same.

CI subset (-n 0, 2 CPU cores): lmpcc 1,000 scenes over the three slot shapes (the issue's
subset; the cheapest kind), gmpcc 45 scenes in 64 slots and shine 45 in 0 slots (the network
with no pedestrian at all), 3 of each kind, with a guidance budget of 16 samples (their
compile time, once per shape, dominates: one shape each keeps CI short), 2 steps per scene
(the state carried), the export's Kalman prediction; 45 lmpcc scenes (every kind in every
shape) through the exported step. The full size (10,000 scenes, every kind, the default
budget, and the exported step) is the benchmark's run; test_fuzz_full is a smaller CPU
version of it over every shape (slow).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import fuzz

SUBSET = {"lmpcc": (1000, fuzz.SLOT_SHAPES), "gmpcc": (45, (64,)), "shine": (45, (0,))}
SAMPLES = 16  # guidance budget of the CI subset (the default is 64)
K = len(fuzz.SCENE_KINDS)


def _fields(obs, i):
    return {f: obs[f][i] for f in fuzz.FIELDS}


def test_layout_gives_every_kind_every_shape():
    kinds, slots = fuzz.layout(2 * K * 3, (0, 12, 64))
    assert kinds[:K].tolist() == list(fuzz.SCENE_KINDS) and kinds[K + 1] == fuzz.SCENE_KINDS[1]
    assert slots[:K].tolist() == [0] * K and slots[K:2 * K].tolist() == [12] * K
    assert slots[2 * K:3 * K].tolist() == [64] * K and slots[3 * K] == 0
    assert {(k, int(s)) for k, s in zip(kinds, slots, strict=True)} == {
        (k, s) for k in fuzz.SCENE_KINDS for s in (0, 12, 64)}


def test_generator_covers_every_kind_and_is_seeded():
    n = 2 * K * len(fuzz.SLOT_SHAPES)
    groups = fuzz.generate(n, seed=3)
    assert list(groups) == list(fuzz.SLOT_SHAPES)
    assert sorted(np.concatenate([g.index for g in groups.values()]).tolist()) == list(range(n))
    again = fuzz.generate(n, seed=3)
    prefix = fuzz.generate(K + 5, seed=3)  # scenes 0..K+4: shapes 0 and 12
    other = fuzz.generate(n, seed=4)
    assert list(prefix) == [0, 12]
    for p, g in groups.items():
        assert g.obs["pedestrian_positions"].shape == (len(g.index), p, 2)
        assert g.obs["pedestrian_mask"].shape == (len(g.index), p)
        assert g.obs["pedestrian_mask"].dtype == bool and g.obs["robot_pose"].dtype == np.float32
        assert set(g.kinds) == set(fuzz.SCENE_KINDS)
        for f in fuzz.FIELDS:
            np.testing.assert_array_equal(g.obs[f], again[p].obs[f])
        if p in prefix:
            m = len(prefix[p].index)
            for f in fuzz.FIELDS:
                np.testing.assert_array_equal(g.obs[f][:m], prefix[p].obs[f])
        assert not np.array_equal(g.obs["robot_pose"], other[p].obs["robot_pose"])
        one, kind = fuzz.scene(int(g.index[-1]), seed=3)
        assert kind == g.kinds[-1]
        for f in fuzz.FIELDS:
            np.testing.assert_array_equal(one[f], g.obs[f][-1])
        _check_kinds(g, p)
    assert groups[64].obs["pedestrian_mask"].sum(-1).max() > 12


def _check_kinds(group, p):
    obs, kinds = group.obs, group.kinds
    invalid = fuzz.robot_invalid(obs)
    _, bad_ped = fuzz.drop_twin(obs)
    pos_ok = np.isfinite(obs["pedestrian_positions"]).all(-1)
    vel_ok = np.isfinite(obs["pedestrian_velocities"]).all(-1)
    mask = obs["pedestrian_mask"]
    for i, kind in enumerate(kinds):
        o = _fields(obs, i)
        present = np.flatnonzero(o["pedestrian_mask"])
        # kinds that need pedestrians (or a free slot) have them where the slots allow
        assert len(present) >= {"overlapping": min(2, p), "robot_in_pedestrian": min(1, p),
                                "pedestrian_on_goal": min(1, p), "nonfinite_pedestrian":
                                min(1, p), "far_10km_nonfinite_pedestrian": min(1, p)
                                }.get(kind, 0), kind
        if kind == "nonfinite_robot":
            assert invalid[i]
        elif kind != "nonfinite_anywhere":
            assert not invalid[i], kind
        if kind in ("nonfinite_pedestrian", "far_10km_nonfinite_pedestrian"):
            assert bad_ped[i] == (p > 0)
        elif kind == "nonfinite_masked":
            assert not bad_ped[i]
            assert (pos_ok[i] & vel_ok[i])[~mask[i]].all() == (p == 0)
        elif kind != "nonfinite_anywhere":
            assert (pos_ok[i] & vel_ok[i]).all(), kind
        if kind == "overlapping" and p >= 2:
            q = o["pedestrian_positions"][present]
            d = np.linalg.norm(q[:, None] - q[None], axis=-1) + 1e9 * np.eye(len(q))
            assert d.min() < 0.5
        elif kind == "robot_in_pedestrian" and p:
            d = np.linalg.norm(o["pedestrian_positions"][present] - o["robot_pose"][:2], axis=-1)
            assert d.min() < 0.3
        elif kind == "pedestrian_on_goal" and p:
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
            assert np.abs(np.concatenate([o["robot_velocity"],
                                          o["pedestrian_velocities"].ravel()])).max() >= fuzz.HUGE
        elif kind == "reverse_speed":
            assert o["robot_velocity"][0] < 0
        elif kind.startswith("far_10km"):
            assert np.linalg.norm(o["robot_pose"][:2]) > 0.9 * fuzz.FAR
    assert 0 <= mask.sum(-1).min() and mask.sum(-1).max() <= p


def test_drop_twin():
    obs = {f: a[:2] for f, a in fuzz.generate(2 * K, seed=0)[12].obs.items()}
    obs["pedestrian_mask"][:] = True
    obs["pedestrian_positions"][0, 1, 0] = np.nan
    obs["pedestrian_velocities"][0, 2, 1] = np.inf
    obs["pedestrian_mask"][1, 3] = False
    obs["pedestrian_positions"][1, 3] = -np.inf  # untracked: nothing to drop
    twin, bad = fuzz.drop_twin(obs, "zero")
    assert bad.tolist() == [True, False]
    assert twin["pedestrian_mask"][0].tolist() == [s != 1 for s in range(12)]
    np.testing.assert_array_equal(twin["pedestrian_velocities"][0, 2], 0.0)
    np.testing.assert_array_equal(twin["pedestrian_positions"][0, 1], 0.0)
    literal, _ = fuzz.drop_twin(obs, "drop")
    assert literal["pedestrian_mask"][0].tolist() == [s not in (1, 2) for s in range(12)]


def _run(planner, groups, steps):
    out = {}
    for p, g in groups.items():
        _, has_bad = fuzz.drop_twin(g.obs)
        out[p] = fuzz.evaluate(planner, g.obs, g.kinds, steps, chunk=len(g.index)
                               + int(has_bad.sum()), index=g.index)
    return out


def _assert_rows_clean(rows, steps=1, huge=True):
    failing = {k: r["examples"][:1] for k, r in rows["kinds"].items()
               if r["failing"] and k != "all"}
    total = rows["kinds"]["all"]
    assert total["nonfinite_commands"] == 0, failing
    assert total["out_of_limit_commands"] == 0, failing
    assert total["contract_violations_total"] == 0, (total["contract_violations"], failing)
    assert total["failing"] == 0, failing
    assert sum(r["count"] for r in rows["shapes"].values()) == total["count"]
    assert all(r["failing"] == 0 for r in rows["shapes"].values())
    # The flags where they must be (the checks above compare them scene by scene).
    # (Shares over steps: a robot whose only bad entry was its velocity is valid again after
    # one step, since the simulated velocity is then its command.)
    bad = rows["kinds"]["nonfinite_robot"]
    assert bad["invalid_input_share"] >= 1 / steps and bad["fallback_share"] >= 1 / steps
    for k in ("crowd", "nonfinite_pedestrian", "nonfinite_masked", "far_10km"):
        assert rows["kinds"][k]["invalid_input_share"] == 0.0, k
    if huge:
        assert rows["kinds"]["huge_speed"]["brake_above_v_max"] > 0  # v0 = 1e3 brakes


def _assert_clean(planner, groups, results, steps):
    result = fuzz.concat(list(results.values()))
    _assert_rows_clean(fuzz.summarize(result, slot_shapes=tuple(groups)), steps)
    m = planner.config.mpc
    commands = result["commands"]
    assert (commands[..., 0] >= m.v_min).all() and (np.abs(commands[..., 1]) <= m.w_max).all()


@pytest.fixture(scope="module")
def lmpcc_run():
    """The lmpcc CI subset: (planner, groups, evaluate's result per shape), 2 steps."""
    planner = fuzz.build("lmpcc")
    n, shapes = SUBSET["lmpcc"]
    groups = fuzz.generate(n, slot_shapes=shapes)
    return planner, groups, _run(planner, groups, steps=2)


# Every kind slow (shine's 26 s on 2 cores, 2026-12-24, cut for CI's budget): the fuzzed scenes
# in CI go through test_exported_step (lmpcc); the guided kinds' masking of bad input:
# tests/test_planner.py's test_nan_input_is_masked_and_flagged.
@pytest.mark.parametrize("kind", [pytest.param("lmpcc", marks=pytest.mark.slow),
                                  pytest.param("gmpcc", marks=pytest.mark.slow),
                                  pytest.param("shine", marks=pytest.mark.slow)])
def test_fuzz_subset(kind, request):
    """SUBSET[kind] (scenes, slot shapes), 2 steps each, through the exported kind's
    Planner.step (vmapped, jitted)."""
    if kind == "lmpcc":
        planner, groups, results = request.getfixturevalue("lmpcc_run")
    else:
        planner = fuzz.build(kind, guidance_samples=SAMPLES)
        n, shapes = SUBSET[kind]
        groups = fuzz.generate(n, slot_shapes=shapes)
        results = _run(planner, groups, steps=2)
    _assert_clean(planner, groups, results, steps=2)


@pytest.fixture(scope="module")
def lmpcc_first():
    """The first K scenes of each slot shape (every kind once per shape; the generator's
    prefix: the same scenes as lmpcc_run's first K of each shape) through jit(Planner.step),
    2 steps: the exported step's reference, without the slow 1,000-scene subset."""
    planner = fuzz.build("lmpcc")
    groups = fuzz.generate(K * len(fuzz.SLOT_SHAPES), slot_shapes=fuzz.SLOT_SHAPES)
    assert {p: len(g.index) for p, g in groups.items()} == dict.fromkeys(fuzz.SLOT_SHAPES, K)
    return planner, groups, _run(planner, groups, steps=2)


def test_exported_step(lmpcc_first, tmp_path):
    """The first 15 scenes of each shape (every kind once per shape) through the exported
    lmpcc step, 0 pedestrian slots included: clean, and the commands of jit(Planner.step)."""
    planner, groups, stepped = lmpcc_first
    runs, diffs = [], []
    for p, g in groups.items():
        loaded = fuzz.export_step(planner, p, tmp_path)
        assert loaded.header["planner"]["pedestrian_slots"] == p
        obs = {f: a[:K] for f, a in g.obs.items()}
        runs.append(fuzz.evaluate_exported(loaded, planner, obs, g.kinds[:K], index=g.index[:K]))
        d = fuzz.command_difference(runs[-1], stepped[p])
        diffs.append((d, fuzz.unbatched_difference(planner, obs, runs[-1], d)))
    rows = fuzz.summarize(fuzz.concat(runs), difference=np.concatenate([d for d, _ in diffs]),
                          unbatched=np.concatenate([u for _, u in diffs]))
    assert list(rows["shapes"]) == ["0", "12", "64"]
    assert rows["kinds"]["all"]["count"] == 3 * K
    _assert_rows_clean(rows, huge=False)
    for d, u in diffs:  # the vmapped run, or else the unbatched step, agrees
        assert np.isfinite(d).all()
        assert (np.where(d > fuzz.DROP_ATOL, u, d) <= fuzz.DROP_ATOL).all(), (d, u)


def test_cli_options():
    args = fuzz.parse_args(["--out", "x"])
    assert args.slot_shapes == fuzz.SLOT_SHAPES == (0, 12, 64) and args.exported == 1000
    args = fuzz.parse_args(["--out", "x", "--slot-shapes", "12,3", "--exported", "0"])
    assert args.slot_shapes == (12, 3) and args.exported == 0
    for bad in (["--slot-shapes", "1,1"], ["--slot-shapes", "-1"], ["--slot-shapes", "a"],
                ["--exported", "-1"]):
        with pytest.raises(SystemExit):
            fuzz.parse_args(["--out", "x", *bad])


@pytest.mark.slow
@pytest.mark.parametrize("prediction", ["kalman", "observed"])
@pytest.mark.parametrize("kind", ["lmpcc", "gmpcc", "shine"])
def test_fuzz_full(kind, prediction):
    """2,000 scenes over the slot shapes, 3 steps, the default guidance budget (minutes per
    case on a CPU)."""
    planner = fuzz.build(kind, prediction)
    groups = fuzz.generate(2000, seed=1)
    _assert_clean(planner, groups, _run(planner, groups, steps=3), steps=3)


def test_nonfinite_velocity_counts_as_zero_under_observed_prediction():
    """The documented rule: a tracked pedestrian with a finite position and a non-finite
    velocity stays an obstacle, standing still (prediction="observed"); the planner does not
    drop a pedestrian whose position it knows."""
    from shine_jax.planner import Observation

    planner = fuzz.build("lmpcc", "observed", unguided_backup=False)
    step = jax.jit(planner.step)
    z = jnp.zeros((12, 2), jnp.float32)
    seen = Observation(robot_pose=jnp.array([0.0, 0.0, 0.0]),
                       robot_velocity=jnp.array([1.0, 0.0]), goal=jnp.array([10.0, 0.0]),
                       pedestrian_positions=z.at[0].set(jnp.array([1.5, 0.1])),
                       pedestrian_velocities=z.at[0].set(jnp.array([jnp.nan, 0.0])),
                       pedestrian_mask=jnp.arange(12) == 0)
    still = seen.replace(pedestrian_velocities=z)
    a = step(planner.init(seen), seen)[0]
    b = step(planner.init(still), still)[0]
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
