"""The reference's goal connection (GuidanceConfig.goal_rule, CandidateConfig.first_goal), the
start and goal push-outs (CandidateConfig.push_out) and benchmarks.candidate_ablation, on small
hand-made scenes: no data needed."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from problem_builders import straight_problem

from benchmarks import candidate_ablation as ablation
from shine_jax import guidance
from shine_jax.guidance import GuidanceConfig
from shine_jax.guidance.roadmap import pick_goal
from shine_train import candidates as cand

# Two goals, both visible and within every limit from anywhere in the sampling box (no
# obstacles, generous speed and acceleration limits): goal 0 (the first in list order) is
# dearer by more than the 0.6 m between them, so the best goal of every connection is goal 1.
GOALS = np.array([[6.0, 0.3], [6.0, -0.3]], np.float32)
GOAL_COSTS = np.array([1.0, 0.0], np.float32)
BASE = GuidanceConfig(horizon_steps=10, n_samples=32, n_paths=2, max_velocity=50.0,
                      max_acceleration=1e3, seed_pedestrians=0, seed_partners=0,
                      bridge_partners=0)
M = 2


def _plan(config: GuidanceConfig):
    n = config.horizon_steps
    return jax.jit(lambda key: guidance.plan(
        key, start=jnp.zeros(2), start_velocity=jnp.array([1.0, 0.0]), goals=GOALS,
        goal_costs=GOAL_COSTS, obstacles=jnp.zeros((M, n + 1, 2)),
        obstacle_radii=jnp.full(M, 0.3), config=config,
        obstacle_mask=jnp.zeros(M, bool)))(jax.random.PRNGKey(0))


@pytest.mark.parametrize("rule, goal", [("first", 0), ("best", 1)])
@pytest.mark.parametrize("path", ["straight", "connectors"])
def test_first_connects_to_the_first_goal_best_to_the_best(rule, goal, path):
    # One class (no obstacles). straight: the straight segment is its cheapest member (every
    # connection goes to the same goal); connectors: no straight segment, only connectors.
    fields = {} if path == "straight" else {"direct_candidate": False}
    r = _plan(dataclasses.replace(BASE, goal_rule=rule, **fields))
    valid = np.asarray(r.valid)
    assert valid.any()
    np.testing.assert_array_equal(np.asarray(r.goal_index)[valid], goal)
    np.testing.assert_allclose(np.asarray(r.paths)[valid, -1], GOALS[goal][None].repeat(
        valid.sum(), 0), atol=1e-5)
    np.testing.assert_allclose(np.asarray(r.goal_cost)[valid], GOAL_COSTS[goal])
    straight = np.linalg.norm(GOALS[goal])
    if path == "straight":
        assert np.asarray(r.length)[0] == pytest.approx(straight, abs=1e-4)
    else:
        assert np.all(np.asarray(r.length)[valid] > straight + 1e-4)  # via a sample


def test_pick_goal():
    fits = jnp.array([[False, True, True], [True, True, False], [False, False, False]])
    score = jnp.array([[0.0, 3.0, 2.0], [5.0, 1.0, 0.0], [1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(pick_goal(fits, score, "first"), [1, 0, 0])
    np.testing.assert_array_equal(pick_goal(fits, score, "best"), [2, 1, 0])


def test_goal_rule_is_validated():
    assert GuidanceConfig().goal_rule == "best" == guidance.TRAINING.goal_rule
    with pytest.raises(ValueError, match="unknown goal_rule 'nearest'"):
        GuidanceConfig(goal_rule="nearest")


def test_reference_preset_sets_the_switches():
    ref, ours = cand.CandidateConfig.reference(), cand.CandidateConfig.ours()
    assert ref.first_goal and ref.push_out and not ours.first_goal and not ours.push_out
    assert ref.guidance().goal_rule == "first" and ours.guidance().goal_rule == "best"
    assert cand.CandidateConfig(first_goal=True).guidance() == cand.training_config(
        goal_rule="first")


def test_push_out_moves_points_radially_to_the_distance():
    centres = jnp.array([[1.0, 0.0], [5.0, 5.0], [0.0, 0.0]])
    mask = jnp.array([True, True, False])  # the last centre is absent
    points = jnp.array([[0.0, 0.0], [1.2, 0.0], [5.0, 5.0], [3.0, 3.0]])
    out = np.asarray(cand.push_out(points, centres, mask, 0.5))
    np.testing.assert_allclose(out, [[0.0, 0.0], [1.5, 0.0], [5.5, 5.0], [3.0, 3.0]],
                               atol=1e-6)  # far: unmoved; near: out along the ray; on: +x


# Slow (two candidate compiles, 21 s on 2 cores, 2026-12-24; cut for CI's budget): the push-out's
# geometry in CI is test_push_out_moves_points_radially_to_the_distance.
@pytest.mark.slow
def test_push_out_plans_a_start_inside_a_neighbour():
    # A neighbour standing 0.3 m beside the start (inside its 0.45 m disk): no candidates
    # without the push-out; with it the start moves out to 0.495 m and the planner finds paths.
    p = straight_problem((0.0, 0.3))
    config = cand.CandidateConfig(n_samples=64)
    kw = {"chunk": 1, "buckets": (), "keep_paths": True}
    stuck = cand.generate(jax.random.PRNGKey(0), p, candidates=config, **kw)
    pushed = cand.generate(jax.random.PRNGKey(0), p,
                           candidates=dataclasses.replace(config, push_out=True), **kw)
    assert not stuck.valid.any() and pushed.valid.any()
    start = pushed.paths[0, np.flatnonzero(pushed.valid[0])[0], 0]
    np.testing.assert_allclose(start, [0.0, 0.3 - cand.START_PUSH_OUT], atol=1e-5)


def _candidates() -> cand.Candidates:
    """Three problems, three slots: 0 right (the shortest is the human's), 1 a J_len error,
    2 one class only (not counted)."""
    valid = np.array([[1, 1, 0], [1, 1, 1], [1, 0, 0]], bool)
    length = np.array([[5, 6, 0], [7, 5, 6], [5, 0, 0]], np.float32)
    labels = np.array([[0, 1, 0], [0, 1, 2], [0, 0, 0]], np.float32)
    h = np.zeros((3, 3, 2), np.float32)
    return cand.Candidates(h=h, valid=valid, length=length, acceleration=np.zeros_like(length),
                           human_h=np.zeros((3, 2), np.float32), labels=labels)


def test_ablation_rows_have_the_documented_fields():
    c = _candidates()
    r = ablation.row("ours", "eth", c, np.ones((3, 2), bool), seconds=1.25)
    assert tuple(r) == ablation.ROW_FIELDS
    assert (r["n"], r["n_len_errors"], r["problems"], r["J_len"]) == (2, 1, 3, 0.5)
    assert r["multi_class"] == pytest.approx(2 / 3) and r["mean_classes"] == 2.0
    lo, hi = r["J_len_ci"]
    assert 0.0 < lo < 0.5 < hi < 1.0
    both = ablation.pooled("ours", [r, r])
    assert tuple(both) == ablation.ROW_FIELDS and both["scene"] == "pooled"
    assert (both["n"], both["n_len_errors"], both["problems"], both["J_len"]) == (4, 2, 6, 0.5)
    assert both["J_len_ci"][1] - both["J_len_ci"][0] < hi - lo  # more problems, tighter
    result = {"commit": "abc", "scenes": ["eth"], "max_problems": 3, "seed": 0,
              "rows": [r, ablation.pooled("ours", [r])]}
    text = ablation.markdown(result)
    assert "| ours | eth | 0.500 [" in text and "| ours | pooled | 0.500 [" in text
    json.dumps(result, allow_nan=False)


def test_ablation_settings():
    assert ablation.setting_config("reference") == cand.CandidateConfig.reference()
    assert ablation.setting_config("ours") == cand.CandidateConfig.ours()
    for name, fields in ablation.SWITCHES.items():
        if fields:  # each switch alone on top of ours: exactly its fields differ
            config = dataclasses.asdict(ablation.setting_config(name))
            ours = dataclasses.asdict(cand.CandidateConfig.ours())
            assert {k for k in ours if k != "name" and config[k] != ours[k]} == set(fields)


@pytest.mark.parametrize("argv, message", [
    (["--scenes", "eth,mars"], "unknown scene(s) mars"),
    (["--settings", "ours,nope"], "unknown setting(s) nope"),
    (["--max-problems", "0"], "positive integer"),
    (["--frobnicate"], "unrecognized arguments"),
])
def test_ablation_rejects_bad_flags(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        ablation.main(["--out", str(tmp_path / "out"), *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
