"""The reference implementation's candidate sets (shine_train.candidates.CandidateConfig) and
the extra
Table I rows (shine_train.evaluate.score), on small hand-made problems: no data needed."""

import dataclasses

import jax
import numpy as np
import pytest
from problem_builders import GOAL, straight_problem

from shine_train import candidates as cand
from shine_train import evaluate, problems


def _generate(config: cand.CandidateConfig, p=None) -> cand.Candidates:
    return cand.generate(jax.random.PRNGKey(0), p or straight_problem(), candidates=config, chunk=1,
                         buckets=(), keep_paths=True)


SMALL = {"n_samples": 64}  # enough for a handful of candidates, fast to compile


def test_presets():
    ours, ref = cand.CandidateConfig.ours(), cand.CandidateConfig.reference()
    assert ours == cand.CandidateConfig() and ours.name == "ours"
    assert (ref.name, ref.longest_first, ref.start_at_rest, ref.direct_and_bridges,
            ref.equal_goal_costs, ref.seed_samples, ref.n_samples, ref.first_goal,
            ref.push_out) == ("reference", True, True, False, True, False, 1000, True, True)
    g = ref.guidance()
    assert (g.candidate_order, g.direct_candidate, g.bridge_partners, g.seed_partners,
            g.seed_pedestrians, g.n_samples, g.goal_rule) == (
        "longest", False, 0, 0, 0, 1000, "first")
    assert ours.guidance() == cand.training_config()  # ours: the training preset, unchanged
    assert cand.CandidateConfig.named("reference") == ref
    with pytest.raises(ValueError, match="unknown candidate generator 'mine'"):
        cand.CandidateConfig.named("mine")
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.n_samples = 3


def test_equal_goal_costs():
    np.testing.assert_allclose(cand.CandidateConfig.reference().goal_costs(), 1.0)
    np.testing.assert_allclose(cand.CandidateConfig.ours().goal_costs(),
                               np.linalg.norm(problems.GOAL_OFFSETS, axis=-1))
    # With distance costs the straight path ends at the human's goal; with equal costs at the
    # nearest corner (5.52 m away instead of 6 m).
    ours = _generate(cand.CandidateConfig(**SMALL))
    equal = _generate(cand.CandidateConfig(equal_goal_costs=True, **SMALL))
    np.testing.assert_allclose(ours.paths[0, 0, -1], GOAL, atol=1e-5)
    assert np.linalg.norm(equal.paths[0, 0, -1] - GOAL) == pytest.approx(np.sqrt(0.5), abs=1e-5)
    assert equal.length[0, 0] < ours.length[0, 0] - 0.3


# Slow (9.5 s on 2 cores, 2026-12-24; cut for CI's budget): the reference preset's candidate
# switches in CI: this file's other tests and tests/test_goal_rule.py.
@pytest.mark.slow
def test_longest_first_keeps_the_longest_member_of_a_class():
    # One class, several members: the straight segment (6 m) and longer detours via samples.
    cheapest = _generate(cand.CandidateConfig(**SMALL))
    longest = _generate(cand.CandidateConfig(longest_first=True, **SMALL))
    assert cheapest.valid[0].sum() == longest.valid[0].sum() == 1  # one class
    assert cheapest.length[0, 0] == pytest.approx(6.0, abs=1e-3)  # its shortest member
    assert longest.length[0, 0] > cheapest.length[0, 0] + 0.5  # its longest member


def test_start_at_rest_changes_j_acc():
    moving = _generate(cand.CandidateConfig(**SMALL))
    rest = _generate(cand.CandidateConfig(start_at_rest=True, **SMALL))
    # The straight path at the human's speed has no acceleration from its own velocity, but
    # the spline must accelerate from rest.
    assert moving.acceleration[0, 0] == pytest.approx(0.0, abs=1e-3)
    assert rest.acceleration[0, 0] > 0.3


# Slow (cut for CI's budget: 911 s at e892c26 on 2 cores, 2026-12-24):
# the reference preset in CI: this file's
# other tests.
@pytest.mark.slow
def test_no_direct_candidate():
    with_direct = _generate(cand.CandidateConfig(**SMALL))
    without = _generate(cand.CandidateConfig(direct_and_bridges=False, **SMALL))
    line = GOAL / np.linalg.norm(GOAL)

    def deviation(path):  # m, largest distance from the straight start-goal line
        return np.max(np.abs(path[:, 0] * line[1] - path[:, 1] * line[0]))

    assert deviation(with_direct.paths[0, 0]) < 1e-5
    assert without.valid[0].any()
    for k in np.flatnonzero(without.valid[0]):
        assert deviation(without.paths[0, k]) > 1e-3


def test_reference_sampler_finds_both_sides_of_a_pedestrian():
    # A pedestrian standing on the route: uniform samples only, no straight or bridge paths,
    # longest first, from rest still find both classes (left and right; H is relative to the
    # straight line, which runs through the pedestrian). With equal goal costs as well, the
    # two sides end at opposite corners and each has H = 0 against its own chord: one class
    # (docs/reference_quirks.md), so the goal costs stay ours here.
    p = straight_problem(neighbour=(3.0, 0.0))
    config = dataclasses.replace(cand.CandidateConfig.reference(), equal_goal_costs=False,
                                 n_samples=256)
    c = _generate(config, p)
    assert c.valid[0].sum() == 2
    assert len(set(c.h[0, c.valid[0], 0].tolist())) == 2
    assert np.all(c.length[0, c.valid[0]] > 6.0)


def _synthetic() -> tuple[cand.Candidates, np.ndarray, np.ndarray]:
    """Five problems, three slots, two pedestrians (see test_table_rows)."""
    inf = 9.0
    h = np.array([
        [[0, 0], [1, 0], [0, 0]],  # 0: easy (the shortest is the human's, H = 0)
        [[0, 0], [1, 0], [0, 1]],  # 1: hard: the human's H = 0 class is longer
        [[0, 0], [1, 0], [0, 0]],  # 2: hard: the human flipped one, the shortest is H = 0
        [[0, 0], [0, 0], [0, 0]],  # 3: one class only: not counted
        [[1, 0], [1, 1], [0, 0]],  # 4: no H = 0 candidate; the shortest is the human's
    ], np.float32)
    valid = np.array([[1, 1, 0], [1, 1, 1], [1, 1, 0], [1, 0, 0], [1, 1, 0]], bool)
    length = np.array([[5, 6, 0], [7, 5, 6], [5, 6, 0], [5, 0, 0], [5, 6, 0]], np.float32)
    human_h = np.array([[0, 0], [0, 0], [1, 0], [0, 0], [1, 0]], np.float32)
    labels = np.array([[0, 1, 0], [0, 1, 2], [1, 0, 0], [0, 0, 0], [0, 1, 0]], np.float32)
    theta = np.array([[0, 1, inf], [1, 0, 2], [1, 0, inf], [0, inf, inf], [0, 1, inf]],
                     np.float32)
    c = cand.Candidates(h=h, valid=valid, length=length,
                        acceleration=np.zeros_like(length), human_h=human_h, labels=labels)
    return c, np.ones((5, 2), bool), theta


def test_table_rows():
    c, mask, theta = _synthetic()
    row = evaluate.score(c, mask, theta)
    assert row["n"] == 4 and row["n_len_errors"] == 2  # problems 0, 1, 2, 4; J_len errs: 1, 2
    assert row["J_len"] == 0.5
    assert row["H0_rule"] == 0.75  # right on 0, 1 (the H = 0 class), 4 (shortest); wrong on 2
    assert row["fewest_flips"] == 0.75  # as H0_rule; on 4 the fewest flips is the shortest
    assert row["n_not_h0"] == 2  # problems 2 and 4
    assert row["J_theta"] == 0.75 and row["J_theta_len_errors"] == 0.5
    assert row["J_theta_len_errors_ci"] == pytest.approx(evaluate.wilson(1, 2))
    lo, hi = row["J_theta_len_errors_ci"]
    assert 0.0 < lo < 0.5 < hi < 1.0
    assert row["J_theta_len_errors_picked_shortest"] == 0.5
    conf = row["confusion_len_errors"]
    assert conf["labels"] == ["H = 0", "one flip", "more"]
    assert conf["network"] == [[0, 1, 0], [0, 1, 0], [0, 0, 0]]
    assert conf["shortest"] == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    sub = evaluate.score(c, mask, theta, len_errors_subset=1)["len_errors_subset"]
    assert sub["n"] == sub["n_len_errors"] == 1 and sub["J_len"] == 0.0
    assert evaluate.score(c, mask, theta, len_errors_subset=1000)["len_errors_subset"]["n"] == 2
    avg = evaluate._average([row, row])
    assert avg["n"] == 8 and avg["n_len_errors"] == 4 and avg["J_theta_len_errors_pooled"] == 0.5


def test_h0_rule_ignores_absent_pedestrians():
    c, mask, _ = _synthetic()
    mask = mask.copy()
    mask[4, 0] = False  # problem 4: the flipped pedestrian is absent: candidate 0 is H = 0
    cost = evaluate.h0_rule_cost(c, mask)
    assert np.argmin(np.where(c.valid, cost, np.inf), -1)[4] == 0
    np.testing.assert_array_equal(evaluate.h_pattern(c.h[4], mask[4]), [0, 1, 0])


def test_wilson_edges():
    assert evaluate.wilson(0, 0) is None
    assert evaluate.wilson(0, 10)[0] == 0.0 and evaluate.wilson(10, 10)[1] == 1.0
    lo, hi = evaluate.wilson(50, 100)
    assert lo == pytest.approx(0.404, abs=1e-3) and hi == pytest.approx(0.596, abs=1e-3)


def test_markdown_shows_the_confusion_where_the_network_misses_len_errors():
    c, mask, theta = _synthetic()
    row = evaluate.score(c, mask, c.length)  # the network as J_len: wrong on every hard one
    result = {"candidates": "reference", "weights": {"eth": "ours"}, "eth": row,
              "avg": evaluate._average([row])}
    text = evaluate.markdown(result)
    assert "Candidates: reference" in text and "folds trained on ours" in text
    assert "| J_theta_len_errors | 0.000" in text and "eth: J_len's errors" in text
