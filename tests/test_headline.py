"""Regression pins of the README's headline behaviour on small fixed inputs (issue 38 item 6):
the shipped network ranks the human's class first on hand-made scenes; the shipped folds score
Table I at or above the H = 0 rule on a fixed subset; the main job's per-planner success on a
fixed set of corridor episodes."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from shine_train.problems import GOAL_OFFSETS, Problems

DT, HISTORY, FUTURE, SLOTS = 0.4, 8, 12, 4
T_HIST = np.arange(-HISTORY + 1, 1) * DT  # the last observation at t = 0
T_FUT = np.arange(FUTURE + 1) * DT
STEP = np.arange(FUTURE + 1)


def _line(p0, v, t):
    return np.asarray(p0, float) + np.asarray(v, float) * t[:, None]


def _problem(human_future, peds, v=(1.2, 0.0)) -> dict:
    """One problem in the human's frame: the human walked +x at v up to the origin, then follows
    human_future (F+1, 2); peds [(position at t = 0, velocity)] walk at constant velocity."""
    hist, fut = np.zeros((SLOTS, HISTORY, 2)), np.zeros((SLOTS, FUTURE + 1, 2))
    mask = np.zeros(SLOTS, bool)
    for i, (p, u) in enumerate(peds):
        hist[i], fut[i], mask[i] = _line(p, u, T_HIST), _line(p, u, T_FUT), True
    return {"robot_history": _line((0, 0), v, T_HIST), "robot_future": human_future,
            "start_velocity": np.asarray(v, float), "neighbour_history": hist,
            "neighbour_present": np.repeat(mask[:, None], HISTORY, 1), "neighbour_future": fut,
            "neighbour_mask": mask, "goals": human_future[-1] + GOAL_OFFSETS,
            "source": np.zeros(3, np.int64), "rotation": np.zeros(()),
            "n_truncated": np.zeros((), np.int64)}


def _swerve(side: float, depth: float = 0.8, speed: float = 1.2):
    """Ahead at speed, out to side x depth metres (+: left) at mid-window and back."""
    return np.stack([speed * T_FUT, side * depth * np.sin(np.pi * STEP / FUTURE)], -1)


#: Everyday encounters, the human's choice the usual one (ETH/UCY walkers keep right):
SCENES = {
    # a person walking head-on, 0.3 m to the human's left: the human keeps right
    "head-on, keep right": _problem(_swerve(-1.0), [((6.0, 0.3), (-1.2, 0.0))]),
    # a person crossing from the right, in the human's way at 2.5 s: the human slows down
    # (0.9 m/s) and passes behind
    "crossing, pass behind": _problem(np.stack([0.9 * T_FUT, 0 * T_FUT], -1),
                                      [((3.0, -3.0), (0.0, 1.2))]),
    # a slow walker (0.4 m/s) 1.5 m ahead, 0.1 m to the right: the human overtakes on the left
    "overtake on the left": _problem(_swerve(1.0), [((1.5, -0.1), (0.4, 0.0))]),
}


def _batch(scenes: dict) -> Problems:
    fields = next(iter(scenes.values()))
    return Problems(**{k: np.stack([s[k] for s in scenes.values()]).astype(
        np.asarray(fields[k]).dtype if k in ("neighbour_present", "neighbour_mask", "source",
                                             "n_truncated") else np.float32)
        for k in fields})


def test_shipped_network_ranks_the_humans_class_first():
    """On each scene the candidate set has at least two classes, one of them the human's
    (label 0), and the shipped all-scene network gives the human's class the lowest cost,
    by a margin of at least 0.5 (costs: about 0.05 against 1.2 today)."""
    from shine_jax import checkpoint
    from shine_train import candidates as cand
    from shine_train import fit

    p = _batch(SCENES)
    c = cand.generate(jax.random.PRNGKey(0), p, chunk=len(p), buckets=())
    params, net_config, _ = checkpoint.load_shipped("all")
    cost = fit.predict(params, p, c, net_config, batch=len(p))
    for i, name in enumerate(SCENES):
        valid = c.valid[i]
        assert valid.sum() >= 2, (name, valid)
        human = valid & (c.labels[i] == 0)
        assert human.sum() == 1, (name, c.labels[i])
        others = np.where(valid & ~human, cost[i], np.inf)
        assert cost[i][human][0] + 0.5 < others.min(), (name, cost[i], c.labels[i])


#: Table I pin: the univ fold (the scene with the most J_len errors) on a fixed random subset.
TABLE1_SCENE, TABLE1_PROBLEMS, TABLE1_SEED = "univ", 64, 0
#: J_theta may be below the H = 0 rule by at most one counted problem's worth (1 / n, n = 46).
TABLE1_EPSILON = 0.025


# Slow (21-37 s on 2 cores, 2026-12-24; cut for CI's budget): the shipped network's ranking in
# CI is test_shipped_network_ranks_the_humans_class_first, the rules' Table I arithmetic
# tests/test_table1_rules.py; `shine evaluate-prediction` prints the table itself.
@pytest.mark.slow
def test_shipped_fold_scores_table1_at_or_above_the_h0_rule(data_dir):
    """Table I (shine_train.evaluate.evaluate_scene, as `shine evaluate-prediction`) on 64 fixed
    univ problems with the shipped leave-one-out fold: J_theta >= H0_rule - TABLE1_EPSILON, and
    J_theta above J_len, whose errors the subset contains (today: J_theta = H0_rule = 1.0,
    J_len 0.913, 4 J_len errors in 46 counted problems)."""
    from shine_jax import checkpoint
    from shine_train import evaluate

    params, net_config, _ = checkpoint.load_shipped(TABLE1_SCENE)
    row = evaluate.evaluate_scene(TABLE1_SCENE, params, net_config, data_dir=data_dir,
                                  max_samples=TABLE1_PROBLEMS, seed=TABLE1_SEED)
    assert row["n_problems"] == TABLE1_PROBLEMS and row["n"] >= TABLE1_PROBLEMS // 2
    assert row["J_theta"] >= row["H0_rule"] - TABLE1_EPSILON, row
    assert row["n_len_errors"] >= 1 and row["J_theta"] > row["J_len"], row
    assert row["human_class_found"] >= 0.95


#: `shine bench`'s per-episode outcomes on its first 8 corridor episodes (seed 0, 12
#: pedestrians, the shipped planner tree: tracked perception, Kalman prediction, planar plant,
#: 30 s timeout), measured 2026-12-24 on the CPU: every planner reaches every goal with the
#: inflation by the filter's uncertainty shipped (before it, SHINE's episode 3 was a passive
#: collision at 16.7 m).
MAIN_JOB_OUTCOMES = {"lmpcc": ["success"] * 8, "gmpcc": ["success"] * 8,
                     "shine": ["success"] * 8}


@pytest.mark.slow  # about 100 s on 2 CPU cores (three planners, 8 episodes of up to 600 steps)
def test_main_job_success_on_eight_corridor_episodes(tmp_path):
    """shine_sim.evaluation.bench.run (the `shine bench` job) with episodes = 8: each planner's
    success
    rate and each episode's outcome equal the values measured (MAIN_JOB_OUTCOMES)."""
    import csv

    from shine_cli import config
    from shine_sim.evaluation import bench

    tree = config.resolve_tree(config.shipped_base(), values={"episodes": 8})
    assert (tree.scenario, tree.seed, tree.pedestrians, tree.env.timeout_steps) == (
        "corridor", 0, 12, 600)
    doc = bench.run(tree, planners=tuple(MAIN_JOB_OUTCOMES), out=tmp_path, progress=False,
                    log=lambda *a: None)
    with open(tmp_path / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    for name, want in MAIN_JOB_OUTCOMES.items():
        got = [r["outcome"] for r in rows if r["planner"] == name]
        assert got == want, (name, got)
        entry = doc["planners"][name]
        assert entry["n_episodes"] == 8
        assert entry["success_rate"] == want.count("success") / 8, name
        assert entry["collision_rate"] == want.count("collision") / 8, name
