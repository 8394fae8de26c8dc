"""shine_jax.selectors: each rule's pick on hand-made candidates."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import selectors

# Four candidates over three pedestrians: 0 flips one and is the shortest valid; 1 is the H = 0
# class; 2 flips two; 3 is invalid and shortest of all.
H = jnp.array([[1, 0, 0], [0, 0, 0], [-1, 1, 0], [0, 0, 0]], jnp.float32)
VALID = jnp.array([True, True, True, False])
LENGTHS = jnp.array([10.0, 12.0, 11.0, 5.0])
ACC = jnp.array([3.0, 2.0, 1.0, 0.1])


def pick(name, **kw):
    args = dict(valid=VALID, lengths=LENGTHS, accelerations=ACC, h=H) | kw
    return int(selectors.choose(name, **args))


def test_each_rule_on_hand_made_candidates():
    assert pick("J_len") == 0
    assert pick("J_acc") == 2
    assert pick("J_mix") == 2  # 13, 14, 12
    assert pick("H0_rule") == 1
    assert pick("fewest_flips") == 1


def test_without_the_h0_class_the_rules_part():
    valid = jnp.array([True, False, True, False])
    assert pick("H0_rule", valid=valid) == 0  # no H = 0 class: the shortest
    h = H.at[0].set(jnp.array([1, 1, 1.0]))  # now 0 flips three, 2 flips two
    assert pick("H0_rule", valid=valid, h=h) == 0  # shortest, flips ignored
    assert pick("fewest_flips", valid=valid, h=h) == 2


def test_absent_pedestrians_do_not_count_and_ties_go_by_length():
    present = jnp.array([False, True, True])  # candidate 0's flip is on an absent person
    assert pick("H0_rule", present=present) == 0  # 0 and 1 are both H = 0 now: shortest
    assert pick("fewest_flips", present=present) == 0
    np.testing.assert_array_equal(selectors.flips(H, present), [0, 0, 1, 0])


def test_random_picks_only_valid_candidates_and_covers_them():
    keys = jax.random.split(jax.random.PRNGKey(0), 200)
    picks = np.asarray(jax.vmap(lambda k: selectors.choose(
        "random", valid=VALID, lengths=LENGTHS, accelerations=ACC, h=H, key=k))(keys))
    assert set(picks.tolist()) == {0, 1, 2}
    with pytest.raises(ValueError, match="key"):
        pick("random")


def test_no_valid_candidate_gives_zero_and_unknown_names_fail():
    assert pick("J_len", valid=jnp.zeros(4, bool)) == 0
    with pytest.raises(ValueError, match="unknown selector"):
        pick("J_best")
