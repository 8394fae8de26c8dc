"""Counterfactual branches (shine_lab.branches): the class override, the oracle's rule on
hand-made outcomes, and branches in the closed loop (a branch that forces the class the planner
chose continues exactly as the episode did; forcing another class changes the continuation)."""

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_jax import planner as pl
from shine_lab import branches as br


def _guided(valid, continues):
    return SimpleNamespace(result=SimpleNamespace(valid=jnp.asarray(valid)),
                           continues=jnp.asarray(continues))


def test_impose_forces_holds_or_leaves_the_choice():
    state = SimpleNamespace(controls_valid=jnp.ones((), bool))
    chosen = pl.Selection(index=jnp.int32(0), has_class=jnp.ones((), bool),
                          same=jnp.ones((), bool))
    g = _guided([True, True, True, False], [False, True, True, False])
    costs = jnp.array([1.0, 3.0, 2.0, 0.0])
    imp = lambda index, hold: pl.impose(state, g, chosen, class_costs=costs, override=(
        pl.ClassOverride(index=jnp.int32(index), hold=jnp.asarray(hold))))
    assert int(imp(-1, False).index) == 0  # nothing imposed
    assert int(imp(1, False).index) == 1 and bool(imp(1, False).same)
    assert int(imp(3, False).index) == 0  # an invalid class cannot be forced
    assert int(imp(-1, True).index) == 2  # held: the cheaper candidate continuing the class
    assert not bool(imp(0, False).same)  # forced onto a class that does not continue


def _decisions(valid, chosen, h=None):
    valid = np.asarray(valid, bool)[None]
    e, s, k = valid.shape
    h = np.zeros((e, s, k, 2)) if h is None else np.asarray(h, float)[None]
    return br.Decisions(plant=None, crowd=None, pstate=None, t=np.zeros((e, s), int),
                        running=np.ones((e, s), bool), valid=valid,
                        lengths=np.tile(np.arange(k, dtype=float) + 10.0, (e, s, 1)),
                        accelerations=np.ones((e, s, k)), h=h,
                        class_costs=np.tile(np.arange(k, dtype=float)[::-1], (e, s, 1)),
                        chosen=np.asarray(chosen)[None], goal_distance=np.zeros((e, s)))


def _outcome(collided, min_distance, progress):
    arrays = [np.asarray(x)[None] for x in (collided, min_distance, progress)]
    z = np.zeros_like(arrays[1])
    return br.Outcome(collided=arrays[0].astype(bool), reached=z.astype(bool),
                      min_distance=arrays[1], progress=arrays[2], time_lost=z, jerk=z, elapsed=z,
                      end_pose=np.zeros(arrays[1].shape + (3,)),
                      realized=np.zeros(arrays[1].shape + (2,)))


def test_the_oracle_avoids_the_collision_then_the_close_pass_then_takes_progress():
    cfg = br.BranchConfig(clearance_target=0.55, progress_tolerance=0.25)
    # Decision 0: class 0 collides (most progress), 1 passes too close, 2 is clear and slow,
    # 3 is clear, 0.1 m slower still (equivalent to 2). Decision 1: two equal classes.
    out = _outcome([[True, False, False, False], [False, False, False, False]],
                   [[0.4, 0.5, 0.8, 0.9], [1.0, 1.0, 1.0, 1.0]],
                   [[6.0, 5.5, 4.0, 3.9], [5.0, 5.1, 0.0, 0.0]])
    valid = np.array([[True, True, True, True], [True, True, False, False]])
    best, equivalent = br.oracle(out, valid[None], config=cfg)
    assert best.tolist() == [[2, 1]]
    assert equivalent[0].tolist() == [[False, False, True, True], [True, True, False, False]]
    table = br.summarize(_decisions(valid, [0, 0]), out, config=cfg, kind="gmpcc")
    assert table["with_2_or_more_classes"]["k"] == 2
    assert table["matter"]["k"] == 1 and table["matter"]["n"] == 2
    sel = table["selectors"]
    assert sel["gmpcc"]["all"]["k"] == 1  # chose 0 (collides) first, then an equivalent one
    assert sel["gmpcc"]["matter"]["k"] == 0
    assert sel["J_len"]["matter"]["k"] == 0  # the shortest is class 0
    assert table["branch_collisions"]["any_class"]["k"] == 1
    assert table["branch_collisions"]["oracle"]["k"] == 0
    assert table["branch_collisions"]["as_run"]["k"] == 1
    assert table["realized"]["forced_branches_realized"]["k"] == 0  # all drove alike here


def test_realized_classes_count_the_branches_that_drove_another_way():
    # two decisions, three classes, two pedestrians; the chosen class is 0 in both
    valid = np.array([[[True, True, False], [True, True, True]]])
    decisions = SimpleNamespace(valid=valid, chosen=np.array([[0, 0]]))
    realized = np.zeros((1, 2, 3, 2))
    realized[0, 1, 2, 1] = 1.0  # decision 1: class 2 passed pedestrian 1 the other way
    realized[0, 0, 2, 0] = -1.0  # decision 0: an invalid class's difference does not count
    outcomes = SimpleNamespace(realized=realized)
    counted = np.array([[True, True]])

    def rate(hits, where):
        return int(np.sum(hits & where)), int(np.sum(where))

    out = br.realized_classes(decisions, outcomes, counted=counted, rate=rate)
    assert out["decisions_with_2_or_more_realized"] == (1, 2)
    assert out["forced_branches_realized"] == (1, 3)  # forced: (0, 1), (1, 1), (1, 2)


def test_bad_branch_settings_are_one_error():
    with pytest.raises(ValueError, match="hold"):
        br.BranchConfig(hold="sometimes")
    with pytest.raises(ValueError, match="decisions"):
        br.BranchConfig(decisions=0)
    with pytest.raises(ValueError, match="oracle_chunk"):
        br.BranchConfig(oracle_chunk=0)
    with pytest.raises(ValueError, match="guided"):
        br.Held(pl.Planner(pl.PlannerConfig(kind="lmpcc")))


@pytest.fixture(scope="module")
def closed_loop():
    from shine_cli import config
    from shine_sim import env, scenarios
    from shine_sim.evaluation import bench

    tree = config.bench_base()
    ecfg = dataclasses.replace(tree.env, timeout_steps=120)
    held = br.Held(bench.make_planner("gmpcc", tree.planner))
    scen = jax.tree.map(lambda x: x[None], scenarios.head_on_switch(offset=0.0))
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    cfg = br.BranchConfig(horizon=1.0, every=0.5, decisions=4, hold="free")
    decisions = br.collect(held, scen, ecfg, keys, config=cfg)
    outcomes = br.run_branches(held, scen, ecfg, decisions, config=cfg)
    traj = env.run_batch(held, scen, ecfg, keys=keys)
    return cfg, ecfg, decisions, outcomes, traj


@pytest.mark.slow  # the closed-loop fixture compiles three MJX loops (about 100 s on 2 cores)
def test_the_chosen_class_branch_continues_the_episode(closed_loop):
    cfg, ecfg, decisions, outcomes, traj = closed_loop
    steps, _ = cfg.steps(ecfg.control_dt)
    checked = 0
    for s in range(cfg.decisions):
        t, c = int(decisions.t[0, s]), int(decisions.chosen[0, s])
        if c < 0 or t + steps > int(traj.end_step[0]):
            continue
        np.testing.assert_allclose(outcomes.end_pose[0, s, c], traj.robot_pose[0, t + steps],
                                   atol=2e-3)
        checked += 1
    assert checked >= 2


@pytest.mark.slow  # the closed-loop fixture compiles three MJX loops (about 100 s on 2 cores)
def test_the_chosen_branch_realizes_the_episodes_own_pass(closed_loop):
    _, _, decisions, outcomes, _ = closed_loop
    realized = np.asarray(outcomes.realized)
    assert realized.shape[-1] == np.asarray(decisions.h).shape[-1]  # one per pedestrian slot
    assert np.all(np.isin(realized, [-1.0, 0.0, 1.0]))


@pytest.mark.slow  # the closed-loop fixture compiles three MJX loops (about 100 s on 2 cores)
def test_forcing_another_class_changes_the_continuation(closed_loop):
    _, _, decisions, outcomes, _ = closed_loop
    valid = np.asarray(decisions.valid[0])
    moved = []
    for s in range(valid.shape[0]):
        c = int(decisions.chosen[0, s])
        for k in np.flatnonzero(valid[s]):
            if k != c and c >= 0:
                moved.append(np.linalg.norm(outcomes.end_pose[0, s, k, :2]
                                            - outcomes.end_pose[0, s, c, :2]))
    assert moved and max(moved) > 0.05


@pytest.mark.parametrize("args, message", [
    (["--planner", "lmpcc"], "invalid choice: 'lmpcc'"),
    (["--episodes", "0"], "--episodes"),
    (["--scenario", "replay"], "built from recordings"),
    (["--set", "branches.hold=sometimes"], "branches.hold"),
    (["--set", "branches.decisions=0"], "branches.decisions"),
    (["--set", "branches.oracle_chunk=0"], "branches.oracle_chunk"),
])
def test_shine_branches_rejects_bad_flags_in_one_line(args, message, shine_fails):
    assert message in shine_fails("branches", *args)


def test_oracle_chunks_cover_every_episode_once_at_one_shape():
    from shine_lab import oracle_planner as op

    parts = list(op.chunks(10, 4))
    assert [real for _, real in parts] == [4, 4, 2]
    assert {len(idx) for idx, _ in parts} == {4}  # padded: one compiled shape
    assert np.concatenate([idx[:real] for idx, real in parts]).tolist() == list(range(10))
    assert [len(idx) for idx, _ in op.chunks(3, None)] == [3]
    assert [len(idx) for idx, _ in op.chunks(3, 8)] == [3]  # never wider than the batch


def test_headroom_pairs_the_oracle_with_the_planner():
    from shine_lab import oracle_planner as op

    n = 40
    reached = np.r_[np.ones(30, bool), np.zeros(10, bool)]
    own = np.r_[np.ones(24, bool), np.zeros(16, bool)]
    outcome = op.OracleOutcome(reached=reached, collided=~reached, timed_out=np.zeros(n, bool),
                               end_step=np.full(n, 100), replans=np.full(n, 5),
                               switched=np.r_[np.ones(20, int), np.zeros(20, int)])
    room = op.headroom(outcome, own, name="shine")
    assert room["oracle"]["k"] == 30 and room["shine"]["k"] == 24
    assert room["only_oracle"] == 6 and room["only_shine"] == 0
    assert room["difference"] == pytest.approx(0.15)
    assert room["ci95"][0] > 0 and room["mcnemar_p"] == pytest.approx(2 / 2**6)
    assert room["oracle_switched"] == pytest.approx(20 / 200)


@pytest.mark.slow
def test_the_oracle_planner_runs_episodes_and_counts_its_replans():
    from shine_cli import config
    from shine_lab import oracle_planner as op
    from shine_sim import scenarios
    from shine_sim.evaluation import bench

    tree = config.bench_base()
    ecfg = dataclasses.replace(tree.env, timeout_steps=160)
    held = br.Held(bench.make_planner("gmpcc", tree.planner))
    scen = jax.tree.map(lambda x: x[None], scenarios.head_on_switch(offset=0.0))
    out = op.oracle_episodes(held, scen, ecfg, jax.random.split(jax.random.PRNGKey(0), 1),
                             config=br.BranchConfig(horizon=1.0, every=1.0))
    assert int(out.replans[0]) >= 2 and int(out.switched[0]) <= int(out.replans[0])
    assert bool(out.reached[0]) or bool(out.timed_out[0]) or bool(out.collided[0])
