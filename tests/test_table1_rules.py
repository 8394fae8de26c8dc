"""Table I's rules beside J_theta on hand-made candidate sets: each rule's pick, the tie-break,
the subset where the human's class is not H = 0, the agreement shares, the paired verdicts and
the reading of files written before J_len's errors were renamed."""

import jax
import numpy as np
import pytest

from shine_train import candidates as cand
from shine_train import evaluate

INF = 9.0


def _problems():
    """Five problems, three slots, three pedestrians.

    0: an H = 0 class (slot 1, the human's) that is not the shortest.
    1: no H = 0 class; slots 1 and 2 flip one pedestrian each, 2 is shorter (the human's).
    2: pedestrians 1 and 2 absent: slot 1 is H = 0 among the present (it would flip two if
       they counted; slot 0, shorter, flips one); slot 2 is invalid (and the shortest); the
       human flipped pedestrian 0 (slot 0).
    3: slots 0 and 1 flip one each at equal length (first index wins); slot 2, the shortest,
       flips two; the human's is slot 1.
    4: one valid class: not counted (its human is not H = 0 either).
    """
    h = np.array([
        [[1, 0, 0], [0, 0, 0], [1, 1, 0]],
        [[1, 1, 0], [1, 0, 0], [0, 0, -1]],
        [[-1, 0, 0], [0, 1, 1], [0, 0, 0]],
        [[0, 1, 0], [1, 0, 0], [1, 1, 0]],
        [[0, 0, 0], [0, 0, 0], [0, 0, 0]],
    ], np.float32)
    valid = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 0], [1, 1, 1], [1, 0, 0]], bool)
    length = np.array([[4, 6, 5], [4, 6, 5], [4, 5, 3], [5, 5, 3], [5, 0, 0]], np.float32)
    mask = np.array([[1, 1, 1], [1, 1, 1], [1, 0, 0], [1, 1, 1], [1, 1, 1]], bool)
    human_h = np.array([[0, 0, 0], [0, 0, -1], [-1, 0, 0], [1, 0, 0], [1, 0, 0]], np.float32)
    labels = np.array([[1, 0, 2], [2, 1, 0], [0, 1, 0], [1, 0, 2], [0, 0, 0]], np.float32)
    theta = np.array([[1, 0, 2], [0, 1, 2], [0, 1, INF], [2, 0, 1], [0, INF, INF]], np.float32)
    c = cand.Candidates(h=h, valid=valid, length=length, acceleration=np.zeros_like(length),
                        human_h=human_h, labels=labels)
    return c, mask, theta


def test_flips_count_only_present_pedestrians():
    c, mask, _ = _problems()
    np.testing.assert_array_equal(evaluate.flips(c.h, mask[:, None, :]),
                                  [[1, 0, 2], [2, 1, 1], [1, 0, 0], [1, 1, 2], [0, 0, 0]])


def test_rule_picks_vmapped_over_problems():
    c, mask, _ = _problems()
    args = (c.h, c.valid, c.length, mask)
    h0 = jax.vmap(evaluate.h0_rule_pick)(*args)
    few = jax.jit(jax.vmap(evaluate.fewest_flips_pick))(*args)
    # 0: both take the H = 0 class; 1: no H = 0 class: the shortest (0) against the shortest of
    # the one-flip classes (2, not 1); 2: the absent pedestrians don't count and the invalid slot
    # is never picked; 3: equal flips and length: the first index (0), not the shortest (2).
    np.testing.assert_array_equal(h0, [1, 0, 1, 2, 0])
    np.testing.assert_array_equal(few, [1, 2, 1, 0, 0])
    np.testing.assert_array_equal(jax.vmap(evaluate.cost_pick)(c.length, c.valid),
                                  [0, 0, 0, 2, 0])


def test_h0_rule_pick_matches_the_cost_form():
    c, mask, _ = _problems()
    cost = evaluate.h0_rule_cost(c, mask)
    np.testing.assert_array_equal(np.argmin(np.where(c.valid, cost, np.inf), -1),
                                  jax.vmap(evaluate.h0_rule_pick)(c.h, c.valid, c.length, mask))


def test_selectors_accuracy_agreement_and_the_not_h0_subset():
    c, mask, theta = _problems()
    row = evaluate.score(c, mask, theta)
    assert row["n"] == 4 and row["n_not_h0"] == 3  # problems 1, 2, 3; 4 is not counted
    assert row["n_len_errors"] == 3  # J_len is right on problem 2 only
    assert (row["J_theta"], row["H0_rule"], row["fewest_flips"], row["J_len"]) == (
        0.75, 0.25, 0.5, 0.25)
    sel = row["selectors"]["all"]
    assert sel["n"] == 4
    acc = {k: v["k"] for k, v in sel["accuracy"].items()}
    assert acc == {"J_theta": 3, "H0_rule": 1, "fewest_flips": 2, "J_len": 1, "J_acc": 1,
                   "J_mix": 1}
    assert sel["accuracy"]["J_theta"]["ci"] == pytest.approx(evaluate.wilson(3, 4))
    # J_theta picks 1, 0, 0, 1; H0_rule 1, 0, 1, 2; fewest_flips 1, 2, 1, 0; J_len 0, 0, 0, 2
    agree = {k: v["k"] for k, v in sel["agreement"].items()}
    assert agree == {"H0_rule": 2, "fewest_flips": 1, "J_len": 2, "J_acc": 2, "J_mix": 2}
    assert sel["agreement"]["H0_rule"]["rate"] == 0.5
    assert sel["agreement"]["H0_rule"]["ci"] == pytest.approx(evaluate.wilson(2, 4))
    pair = sel["paired"]["fewest_flips"]
    assert (pair["both"], pair["only_J_theta"], pair["only_rule"], pair["neither"]) == (
        1, 2, 1, 0)
    assert pair["difference"] == 0.25 and pair["verdict"] == "tie"

    sub = row["selectors"]["not_h0"]
    assert sub["n"] == 3
    assert {k: v["k"] for k, v in sub["accuracy"].items()} == {
        "J_theta": 2, "H0_rule": 0, "fewest_flips": 1, "J_len": 1, "J_acc": 1, "J_mix": 1}
    assert sub["agreement"]["H0_rule"]["k"] == 1 and sub["agreement"]["fewest_flips"]["k"] == 0

    avg = evaluate._average([row, row])
    assert avg["n_not_h0"] == 6
    pooled = avg["selectors"]["not_h0"]
    assert pooled["n"] == 6 and pooled["accuracy"]["J_theta"]["k"] == 4
    assert pooled["accuracy"]["J_theta"]["ci"] == pytest.approx(evaluate.wilson(4, 6))
    assert pooled["paired"]["H0_rule"]["only_J_theta"] == 4


def test_paired_verdicts():
    assert evaluate.paired(0, 0, 0, 0)["verdict"] == "tie"
    assert evaluate.paired(0, 0, 0, 0)["difference"] is None
    assert evaluate.paired(50, 0, 0, 0)["verdict"] == "tie"
    assert evaluate.paired(1, 2, 0, 1)["verdict"] == "tie"
    # 4 of 483 won, none lost: a t interval over the problems would exclude 0; McNemar's p is
    # 0.125 and Newcombe's interval holds 0
    small = evaluate.paired(479, 4, 0, 0)
    assert small["verdict"] == "tie" and small["mcnemar_p"] == pytest.approx(0.125)
    better = evaluate.paired(60, 30, 2, 8)
    assert better["verdict"] == "J_theta" and better["difference"] == pytest.approx(0.28)
    lo, hi = better["interval"]
    assert 0 < lo < 0.28 < hi
    assert (better["both"], better["neither"], better["n"]) == (60, 8, 100)
    assert evaluate.paired(60, 2, 30, 8)["verdict"] == "rule"
    assert better["mcnemar_p"] < 1e-5


def test_markdown_shows_the_rules_and_ties():
    c, mask, theta = _problems()
    row = evaluate.score(c, mask, theta)
    text = evaluate.markdown({"eth": row, "avg": evaluate._average([row])})
    assert "| fewest_flips | 0.500 |" in text
    assert "human's class is not H = 0" in text
    assert "| J_theta - fewest_flips | +0.250 [" in text and "] tie |" in text
    assert "| J_theta picks as H0_rule | 0.500 [" in text
    assert "| n_not_h0 | 3 | 3 |" in text


def test_markdown_reads_files_written_before_the_rename():
    c, mask, theta = _problems()
    row = evaluate.score(c, mask, theta, len_errors_subset=2)
    new = {v: k for k, v in evaluate.LEGACY_KEYS.items()}
    old_row = {new.get(k, k): v for k, v in row.items() if k not in ("selectors", "n_not_h0",
                                                                    "fewest_flips")}
    old_row["hard_subset"] = {new.get(k, k): v for k, v in row["len_errors_subset"].items()
                              if k != "selectors"}
    assert "J_theta_hard" in old_row and "n_hard" in old_row["hard_subset"]
    up = evaluate.upgrade({"eth": old_row})
    assert up["eth"]["J_theta_len_errors"] == row["J_theta_len_errors"]
    assert up["eth"]["len_errors_subset"]["n_len_errors"] == 2
    text = evaluate.markdown({"eth": old_row})
    assert f"| J_theta_len_errors | {row['J_theta_len_errors']:.3f}" in text
    assert "| n_len_errors | 3 |" in text and "J_len-errors subset" in text
