"""benchmarks.class_coverage: classes, oracle union, recall, guidance settings, a quick run."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from benchmarks import class_coverage as cc

# --- pure functions on synthetic arrays -----------------------------------------------------------


def test_class_keys_rounds_dedupes_and_skips_invalid():
    h = np.array([[0.0, 1.0], [1e-4, 0.9999], [-1.0, 0.0], [5.0, 5.0], [-0.9999, 0.0]])
    valid = np.array([True, True, True, False, True])
    assert cc.class_keys(h, valid) == [(0, 1), (-1, 0)]  # slot order, duplicates once
    assert cc.class_keys(h, np.zeros(5, bool)) == []
    assert all(isinstance(x, int) for x in cc.class_keys(h, valid)[0])


def test_oracle_union_keeps_least_cost_per_class():
    a = (np.array([[0.0], [1.0], [-1.0]]), np.array([True, True, False]),
         np.array([5.0, 6.0, 1.0]))
    b = (np.array([[1.0], [0.0]]), np.array([True, True]), np.array([5.5, 7.0]))
    out = cc.oracle_union(a, b)
    assert out == {(0,): 5.0, (1,): 5.5}  # the invalid (-1,) slot at cost 1 is ignored
    more = cc.oracle_union((np.array([[-1.0]]), np.array([True]), np.array([9.0])), into=out)
    assert more is out and out[(-1,)] == 9.0 and len(out) == 3
    assert cc.oracle_union() == {}


def test_recall_of_cheapest_basic_fewer_than_k_and_empty():
    classes, costs = [(0,), (1,), (-1,), (2,)], [1.0, 2.0, 3.0, 4.0]
    assert cc.recall_of_cheapest(classes, costs, [(0,), (1,)], 2) == 1.0
    assert cc.recall_of_cheapest(classes, costs, [(0,), (-1,)], 2) == 0.5
    assert cc.recall_of_cheapest(classes, costs, [(2,)], 2) == 0.0
    assert cc.recall_of_cheapest(classes, costs, [(5,)], 4) == 0.0  # not in the oracle
    # An oracle with fewer than K classes: K' = its size.
    assert cc.recall_of_cheapest(classes[:2], costs[:2], [(1,), (0,)], 4) == 1.0
    assert cc.recall_of_cheapest(classes[:2], costs[:2], [(1,)], 4) == 0.5
    assert math.isnan(cc.recall_of_cheapest([], [], [(0,)], 4))


def test_recall_ties_at_the_kth_cost_count_and_are_capped():
    classes, costs = [(0,), (1,), (-1,)], [1.0, 2.0, 2.0]  # (1,) and (-1,) tie for 2nd
    assert cc.cheapest_classes(classes, costs, 2) == {(0,), (1,), (-1,)}
    assert cc.recall_of_cheapest(classes, costs, [(0,), (-1,)], 2) == 1.0
    assert cc.recall_of_cheapest(classes, costs, [(0,), (1,)], 2) == 1.0
    assert cc.recall_of_cheapest(classes, costs, [(0,), (1,), (-1,)], 2) == 1.0  # capped at K
    assert cc.recall_of_cheapest(classes, costs, [(1,), (-1,)], 2) == 1.0


def test_pack_unpack_and_evaluate():
    oracles = [{(0, 0): 1.0, (1, 0): 2.0}, {}]
    packed = cc.pack_oracle(oracles, [{(0, 0): 1, (1, 0): 3}, {}], 2)
    assert packed["classes"].shape == (2, 2, 2) and list(packed["count"]) == [2, 0]
    assert cc.unpack_oracle(packed) == oracles
    found = [[[(0, 0)], [(0, 0), (1, 0), (0, 1)]], [[], [(1, 1)]]]
    row = cc.evaluate(found, oracles, 4)
    assert row["scenes"] == 2 and row["scenes_with_oracle"] == 1
    assert row["recall_at_k"] == pytest.approx(0.75)  # (1/2 + 2/2) / 2; scene 2 has no oracle
    assert row["mean_classes_returned"] == pytest.approx((1 + 3 + 0 + 1) / 4)
    assert row["share_more_than_one"] == pytest.approx(0.25)
    assert row["share_3_plus"] == pytest.approx(0.25)
    assert row["returned_outside_oracle"] == pytest.approx(2 / 5)
    assert row["oracle_classes_mean"] == 1.0


# --- common labels: one reference line per scene -------------------------------------------------

N_HAND = 20


def _via(mid, goal, n=N_HAND):
    """Piecewise-linear path (n+1, 2) from the origin through mid (at the half) to goal."""
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    mid, goal = np.asarray(mid, np.float64), np.asarray(goal, np.float64)
    return np.where(t <= 0.5, 2 * t * mid, mid + (2 * t - 1) * (goal - mid)).astype(np.float32)


def _two_goal_scene():
    """A static pedestrian at (5, 0); goals A (10, 2) (cost 0) and B (10, -2) (cost 1): the
    straight line to A passes above the pedestrian, the one to B below it. Paths: above to A,
    above to B, below to A. Returns (start, goals, goal_costs, obstacles (1, N+1, 2), paths,
    costs J_len + goal cost)."""
    start = np.zeros(2, np.float32)
    goals = np.array([[10.0, 2.0], [10.0, -2.0]], np.float32)
    goal_costs = np.array([0.0, 1.0], np.float32)
    ped = np.broadcast_to(np.array([5.0, 0.0], np.float32), (1, N_HAND + 1, 2)).copy()
    paths = np.stack([_via([5.0, 1.0], goals[0]), _via([5.0, 1.0], goals[1]),
                      _via([5.0, -1.0], goals[0])])
    length = np.sum(np.linalg.norm(np.diff(paths, axis=1), axis=-1), axis=-1)
    cost = length + goal_costs[[0, 1, 0]]
    return start, goals, goal_costs, ped, paths, cost


def _labels(paths, start, goals, goal_costs, ped):
    from shine_jax import homology

    own = np.asarray(homology.h_signature(paths, ped))
    line = cc.common_line(start, goals, goal_costs, N_HAND)
    common = np.asarray(cc.common_h(paths, np.ones(len(paths), bool), line, ped,
                                    np.ones(1, bool)))
    return own, common


def test_common_line_picks_the_least_distance_plus_cost_goal_first_on_ties():
    start = np.array([1.0, 1.0], np.float32)
    goals = np.array([[4.0, 5.0], [1.0, 4.0], [-2.0, 1.0]], np.float32)  # distances 5, 3, 3
    line = np.asarray(cc.common_line(start, goals, np.array([0.0, 0.5, 0.5], np.float32), 4))
    assert line.shape == (5, 2)
    np.testing.assert_allclose(line[0], start)
    np.testing.assert_allclose(line[-1], goals[1])  # 3.5 twice: the first of the tie
    np.testing.assert_allclose(line[2], (start + goals[1]) / 2, atol=1e-6)  # constant velocity
    line = np.asarray(cc.common_line(start, goals, np.array([0.0, 3.0, np.nan], np.float32), 4))
    np.testing.assert_allclose(line[-1], goals[0])  # 5 < 6; a NaN score never wins


def test_goal_variants_differ_in_own_labels_but_share_the_common_label():
    start, goals, goal_costs, ped, paths, _ = _two_goal_scene()
    own, common = _labels(paths, start, goals, goal_costs, ped)
    # Both "above" paths pass the pedestrian on the same physical side, but the straight line to
    # B passes below it: own labels 0 (to A) and +-1 (to B).
    assert cc.class_keys(own, np.ones(3, bool)) == [(0,), (1,), (-1,)]
    # One line (to A: 10.2 m + 0 < 10.2 m + 1) for all: both "above" paths are (0,).
    assert cc.class_keys(common, np.ones(3, bool)) == [(0,), (-1,)]
    # Masked obstacles and invalid slots are 0, as in GuidanceResult.h.
    line = cc.common_line(start, goals, goal_costs, N_HAND)
    masked = np.asarray(cc.common_h(paths, np.array([True, True, True]), line, ped,
                                    np.zeros(1, bool)))
    assert np.all(masked == 0)
    invalid = np.asarray(cc.common_h(paths, np.array([True, True, False]), line, ped,
                                     np.ones(1, bool)))
    assert invalid[2, 0] == 0 and invalid[0, 0] == 0


def test_common_labels_with_one_goal_equal_the_own_labels():
    from shine_jax import homology

    start, goals, goal_costs, ped, paths, _ = _two_goal_scene()
    for g in range(2):
        to_g = np.stack([_via([5.0, 1.0], goals[g]), _via([5.0, -1.0], goals[g])])
        own = np.asarray(homology.h_signature(to_g, ped))
        common = np.asarray(cc.common_h(to_g, np.ones(2, bool), cc.common_line(
            start, goals[g:g + 1], goal_costs[g:g + 1], N_HAND), ped, np.ones(1, bool)))
        np.testing.assert_array_equal(own, common)


def test_common_oracle_merges_goal_variants_and_raises_recall():
    start, goals, goal_costs, ped, paths, cost = _two_goal_scene()
    own, common = _labels(paths, start, goals, goal_costs, ped)
    ok = np.ones(3, bool)
    oracle = cc.oracle_union((own, ok, cost))
    oracle_common = cc.oracle_union((common, ok, cost))
    assert len(oracle) == 3 and len(oracle_common) == 2
    # The two "above" classes merge and keep the cheaper (to A: no goal cost).
    assert oracle_common[(0,)] == pytest.approx(min(cost[0], cost[1]))
    assert oracle_common[(-1,)] == pytest.approx(cost[2])
    # K = 2: the own oracle's cheapest are "above to A" (10.2) and "below to A" (10.9); the
    # planner returned "above to B" and "below to A": own recall 1/2, common recall 1.
    sel = np.array([False, True, True])
    found = [[cc.class_keys(own, sel)], [cc.class_keys(own, np.array([True, True, False]))]]
    found_common = [[cc.class_keys(common, sel)],
                    [cc.class_keys(common, np.array([True, True, False]))]]
    row = cc.evaluate_labellings(found, [oracle, oracle], found_common,
                                 [oracle_common, oracle_common], 2)
    # Scene 1: own 1/2, common 1; scene 2 (above to A and to B): own 1/2, common 1/2.
    assert row["recall_at_k"] == pytest.approx(0.5)
    assert row["recall_at_k_common"] == pytest.approx(0.75)
    assert row["recall_at_k_common"] >= row["recall_at_k"]
    assert row["mean_classes_returned"] == pytest.approx(2.0)  # = n_valid
    assert row["mean_classes_returned_common"] == pytest.approx(1.5)  # scene 2: one class
    assert row["share_more_than_one_common"] == pytest.approx(0.5)
    assert row["oracle_classes_mean"] == 3.0 and row["oracle_classes_mean_common"] == 2.0
    assert row["returned_outside_oracle_common"] == 0.0
    assert len(row["recall_at_k_common_ci"]) == 2
    assert "scenes_with_oracle_common" not in row and "k_common" not in row
    own_keys = {k for k in row if not k.endswith(("_common", "_common_ci"))}
    assert {k for k in row if k not in own_keys} == {
        k[:-3] + "_common_ci" if k.endswith("_ci") else k + "_common"
        for k in own_keys - {"scenes", "k", "scenes_with_oracle"}}
    table = cc.markdown_table([{**row, "family": "two_goals", "ms_per_plan_batched": 1.0}])
    assert "recall@K common [95%]" in table.splitlines()[0]
    assert "| 0.50 [0.50, 0.50] (K=2) | 0.75 [0.50, 1.00] |" in table


def test_pack_unpack_both_labellings_and_the_format_in_the_digest(monkeypatch):
    from shine_jax.guidance import GuidanceConfig

    own = [{(0, 1): 1.0, (1, 1): 2.0}]
    common = [{(0, 0): 1.0}]
    packed = {**cc.pack_oracle(own, [{(0, 1): 1, (1, 1): 2}], 2),
              **cc.pack_oracle(common, [{(0, 0): 3}], 2, cc.COMMON)}
    assert {"classes", "classes_common", "found_by_common", "count_common"} <= set(packed)
    assert cc.unpack_oracle(packed) == own and cc.unpack_oracle(packed, cc.COMMON) == common
    scenes = cc.crossing_scenes(np.random.default_rng(0), 1, GuidanceConfig())
    digest = cc.oracle_digest(scenes, {"a": 1})
    assert cc.oracle_digest(scenes, {"a": 1}) == digest
    monkeypatch.setattr(cc, "ORACLE_FORMAT", cc.ORACLE_FORMAT - 1)
    assert cc.oracle_digest(scenes, {"a": 1}) != digest  # old cache files are not read


def test_bootstrap_interval_brackets_the_mean():
    x = np.random.default_rng(0).uniform(size=50)
    lo, hi = cc.bootstrap_interval(x)
    assert lo < x.mean() < hi
    assert cc.bootstrap_interval(np.array([0.5, np.nan])) == (0.5, 0.5)
    assert all(math.isnan(v) for v in cc.bootstrap_interval(np.array([np.nan])))


# --- the evaluated planner's guidance: --set planner.guidance.X ---------------------------------


def test_guidance_overrides_from_the_tree():
    from shine_cli import config

    tree = config.resolve_tree(config.offline_base(), assignments=[
        "planner.guidance.n_samples=128", "planner.guidance.bridge_partners=0",
        "planner.v_max=1.2"])
    out = cc.guidance_overrides(tree.planner)
    assert out == {"n_samples": 128, "bridge_partners": 0, "max_velocity": 1.2}
    evaluated = cc.apply_overrides(cc.family_config("eth_ucy"), out)
    assert (evaluated.n_samples, evaluated.max_velocity, evaluated.horizon_steps) == (128, 1.2, 12)
    assert cc.guidance_overrides(config.offline_base().planner) == {}


@pytest.mark.parametrize("item, message", [
    ("planner.guidance.no_such_field=1", "unknown config key"),
    ("planner.guidance.n_samples=1.5", "integer"),
    ("planner.horizon_steps=10", "fixed"),
    ("planner.guidance.n_samples=0", "n_samples"),
])
def test_guidance_settings_errors_exit_2(item, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cc.main(["--out", str(tmp_path), "--families", "crossing", "--set", item])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "class_coverage.json").exists()


def test_oracle_configs_are_independent_of_the_evaluated_config():
    from shine_jax.guidance import GuidanceConfig

    configs = cc.oracle_configs(GuidanceConfig(), 512)
    for config in configs.values():
        assert config.n_samples == 512 and config.n_paths == cc.ORACLE_SIZE["n_paths"]
    names = {f.name for f in dataclasses.fields(GuidanceConfig)}
    if "seed_pedestrians" in names and GuidanceConfig().seed_pedestrians != 0:
        assert configs["seed_pedestrians=0"].seed_pedestrians == 0
        assert len(configs) == 2
    else:
        assert list(configs) == ["default"]


# --- scene families -------------------------------------------------------------------------------


def test_scene_families_shapes_and_determinism():
    from shine_jax.guidance import GuidanceConfig

    config = GuidanceConfig()
    n1 = config.horizon_steps + 1
    for make in (cc.crossing_scenes, cc.head_on_scenes):
        a = make(np.random.default_rng(3), 5, config)
        b = make(np.random.default_rng(3), 5, config)
        assert set(a) == set(cc.ARGS)
        assert a["obstacles"].shape == (5, 2, n1, 2) and a["obstacle_mask"].dtype == bool
        assert a["goals"].shape == (5, 1, 2) and a["start"].shape == (5, 2)
        for name in cc.ARGS:
            np.testing.assert_array_equal(a[name], b[name])
    crowd = cc.crowd_scenes(np.random.default_rng(0), 3, config, 24)
    assert crowd["obstacles"].shape == (3, 24, n1, 2) and crowd["obstacle_mask"].all()


def test_guidance_inputs_match_the_planner_step():
    from shine_jax.planner import PlannerConfig, goal_grid

    cfg = PlannerConfig(kind="gmpcc")
    snaps = {"robot_pose": np.array([[1.0, 0.5, 0.3]], np.float32),
             "robot_velocity": np.array([[1.2, 0.1]], np.float32),
             "goal": np.array([[30.0, 0.0]], np.float32),
             "pedestrian_positions": np.array([[[5.0, 1.0], [8.0, -1.0]]], np.float32),
             "pedestrian_velocities": np.array([[[-1.0, 0.0], [0.5, 0.2]]], np.float32),
             "pedestrian_mask": np.array([[True, False]])}
    s = cc.guidance_inputs(snaps, cfg)
    n = cfg.mpc.horizon_steps
    assert s["obstacles"].shape == (1, 2, n + 1, 2)
    np.testing.assert_allclose(s["obstacles"][0, 0, -1], [5.0 - n * cfg.mpc.dt, 1.0], atol=1e-5)
    assert not s["obstacle_mask"][0, 1] and np.all(s["obstacles"][0, 1] == 0)
    np.testing.assert_allclose(s["start_velocity"][0], 1.2 * np.array([np.cos(0.3),
                                                                     np.sin(0.3)]), rtol=1e-5)
    goals, goal_costs = goal_grid(snaps["robot_pose"][0, :2], snaps["goal"][0], cfg)
    np.testing.assert_allclose(s["goals"][0], goals, atol=1e-5)
    np.testing.assert_allclose(s["goal_costs"][0], goal_costs, atol=1e-5)
    assert np.all(s["obstacle_radii"] == np.float32(cfg.planning_radius))


# --- the planner on a scene with known classes ----------------------------------------------------


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# the sides of a static pedestrian in CI:
# test_static_pedestrian_sides_match_h.
@pytest.mark.slow
def test_one_static_pedestrian_has_two_classes_and_recall_one():
    """Start (0, 0), goal (10, 0), a static pedestrian at (5, 0.05) m: the straight line passes
    just below it and is blocked, so exactly two classes exist: below it (the straight line's
    side, h = 0) and above it (h = +-1)."""
    import jax

    from shine_jax.guidance import GuidanceConfig

    config = GuidanceConfig(horizon_steps=40, dt=0.25, n_samples=128)  # 10 s, v_max 1.5 m/s
    n = config.horizon_steps
    ped = np.broadcast_to(np.array([5.0, 0.05], np.float32), (1, 1, n + 1, 2))
    scenes = {"start": np.zeros((1, 2), np.float32),
              "start_velocity": np.array([[1.0, 0.0]], np.float32),
              "goals": np.array([[[10.0, 0.0]]], np.float32),
              "goal_costs": np.zeros((1, 1), np.float32), "obstacles": ped.copy(),
              "obstacle_radii": np.full((1, 1), 0.3, np.float32),
              "obstacle_mask": np.ones((1, 1), bool)}
    # Oracle: the union over 4 keys (the same config: one compilation for the whole test).
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    (h, valid, cost, n_valid, h_common), _, _ = cc.run_plans(config, scenes, keys,
                                                             np.zeros(6, int), 6)
    # One goal: the common line is every path's own reference line, so the labels agree.
    assert h_common.shape == h.shape
    np.testing.assert_array_equal(np.where(valid[..., None], h_common, 0), h_common)
    np.testing.assert_array_equal(h_common, h)
    oracle = cc.oracle_union(*zip(h[:4], valid[:4], cost[:4], strict=True))
    assert len(oracle) == 2 and (0,) in oracle
    other = next(c for c in oracle if c != (0,))
    assert abs(other[0]) == 1
    assert all(9.9 < c < 11.0 for c in oracle.values())  # a little over 10 m, no goal cost
    # Evaluated plans (the other 2 keys) at K = 4: both classes, recall@2 = 1, for every key.
    classes = list(oracle)
    for i in (4, 5):
        found = cc.class_keys(h[i], valid[i])
        assert set(found) == set(oracle) and n_valid[i] == 2
        assert cc.recall_of_cheapest(classes, [oracle[c] for c in classes], found, 2) == 1.0


def test_static_pedestrian_sides_match_h():
    """The path above the pedestrian (y > 0.05 at x = 5) has h != 0; the one below has h = 0."""
    import jax

    from shine_jax import guidance

    config = guidance.GuidanceConfig(horizon_steps=40, dt=0.25, n_samples=128)
    n = config.horizon_steps
    ped = np.broadcast_to(np.array([5.0, 0.05], np.float32), (1, n + 1, 2))
    r = jax.jit(guidance.plan, static_argnames="config")(
        jax.random.PRNGKey(1), start=np.zeros(2, np.float32),
        start_velocity=np.array([1.0, 0.0], np.float32),
        goals=np.array([[10.0, 0.0]], np.float32), goal_costs=np.zeros(1, np.float32),
        obstacles=ped, obstacle_radii=np.full(1, 0.3, np.float32), config=config)
    seen = set()
    for k in np.flatnonzero(np.asarray(r.valid)):
        path = np.asarray(r.paths[k])
        y_at_5 = np.interp(5.0, path[:, 0], path[:, 1])
        above = y_at_5 > 0.05
        assert (round(float(r.h[k, 0])) != 0) == above
        seen.add(above)
    assert seen == {True, False}


# --- end to end -----------------------------------------------------------------------------------


@pytest.mark.slow
def test_quick_run_writes_json_and_reuses_the_oracle(tmp_path):
    out = tmp_path / "out"
    argv = ["--out", str(out), "--quick", "--families", "crossing", "--scenes", "2", "--keys",
            "1", "--oracle-samples", "128"]
    assert cc.main(argv) == 0
    report = json.loads((out / "class_coverage.json").read_text())
    (row,) = report["rows"]
    assert row["family"] == "crossing" and row["scenes"] == 2 and row["k"] == 4
    assert 0.0 <= row["recall_at_k"] <= 1.0 and row["oracle_classes_mean"] >= 1
    # One goal: both labellings agree.
    assert row["recall_at_k_common"] == row["recall_at_k"]
    assert row["oracle_classes_mean_common"] == row["oracle_classes_mean"]
    assert row["mean_classes_returned_common"] == row["mean_classes_returned"]
    assert "default" in row["oracle_classes_by_planner_common"]
    assert f"oracle_v{cc.ORACLE_FORMAT}_crossing" in row["oracle_cache"]
    assert report["families"]["crossing"]["oracle_configs"]["default"]["n_paths"] == 16
    md = (out / "class_coverage.md").read_text()
    assert "| crossing | 2 |" in md and "recall@K" in md and "recall@K common" in md
    # The "before" planner on the same oracle: read from the cache, not recomputed.
    assert cc.main(argv + ["--set", "planner.guidance.bridge_partners=0"]) == 0
    again = json.loads((out / "class_coverage.json").read_text())
    assert again["rows"][0]["oracle_seconds"] == "cached"
    assert again["rows"][0]["oracle_classes_mean"] == row["oracle_classes_mean"]
    assert again["guidance_overrides"] == {"bridge_partners": 0}
