"""`shine tune` end to end at a tiny size (shine_lab.tune): tune.json, the held-out loop."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from shine_lab import diff
from shine_sim import env
from shine_sim.evaluation import bench


@pytest.mark.slow
def test_tune_end_to_end_compiles_the_held_out_loop_once(tmp_path, monkeypatch):
    """A tiny `shine tune` (LMPCC, Adam and the ES): tune.json has the theta before and after,
    the held-out figures paired by seed, the tuned values as config keys; the held-out closed
    loop runs every theta from one compilation. (About 80 s on one CPU core: slow.)"""
    from shine_cli import config
    from shine_cli.tune import QUICK
    from shine_lab import tune

    tree = config.resolve_tree(config.bench_base(), values={
        **QUICK, "planner.kind": "lmpcc", "tune.params": "mpc.w_goal", "tune.eval_episodes": 3,
        "env.timeout_steps": 40})
    made = []

    class Recording(tune.HeldOut):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(tune, "HeldOut", Recording)
    result = tune.tune(tree, out=tmp_path, derived=config.DERIVED, progress=False,
                       log=lambda *_: None)
    saved = json.loads((tmp_path / "tune.json").read_text())
    assert (tmp_path / "tune.png").stat().st_size > 0
    assert set(saved["runs"]) == {"adam", "random"}
    assert set(saved["held_out"]) == {"before", "adam", "random"}
    assert saved["paired"]["adam"]["episodes"] == 3
    w = saved["runs"]["adam"]["theta_after"]["mpc.w_goal"]
    assert saved["config"]["planner"]["mpc"]["w_goal"] == pytest.approx(w)
    assert result["theta_before"]["mpc.w_goal"] == pytest.approx(tree.planner.mpc.w_goal)

    (held,) = made  # it ran before, Adam's and the ES's theta
    assert held._run._cache_size() == 1
    before = held(diff.initial_theta(("mpc.w_goal",), tree.planner, tree.env))
    assert held._run._cache_size() == 1
    assert int(np.sum(before["success"])) == round(
        saved["held_out"]["before"]["success"]["rate"] * 3)


def test_held_out_loop_under_the_configured_theta_is_the_benchmark_loop():
    """tune's held-out closed loop takes theta as arrays (one compilation for every theta);
    under the configured values it is the plain benchmark loop of the configured planner, so
    "before" is the planner as `shine bench` runs it."""
    from shine_cli import config
    from shine_lab import tune
    from shine_sim.evaluation import metrics

    tree = config.resolve_tree(config.bench_base(), values={
        "planner.kind": "lmpcc", "tune.params": "mpc.w_goal", "tune.eval_episodes": 2,
        "env.plant": "kinematic", "env.timeout_steps": 30})
    held = tune.HeldOut(tree, None)
    theta0 = diff.initial_theta(("mpc.w_goal",), tree.planner, tree.env)
    before = held(theta0)
    other = held({"mpc.w_goal": np.float32(theta0["mpc.w_goal"] + 1.0)})  # numpy: same program
    assert held._run._cache_size() == 1
    assert set(before) >= {"success", "collision", "avg_jerk"}
    assert not np.allclose(before["path_length"], other["path_length"])
    planner = bench.make_planner("lmpcc", tree.planner)
    traj = env.run_batch(planner, held.scenarios, tree.env, keys=held.keys)
    plain = metrics.batch_metrics(jax.tree.map(np.asarray, traj), tree.env.control_dt,
                                  tree.metrics)
    np.testing.assert_array_equal(before["success"], plain["success"])
    np.testing.assert_allclose(before["path_length"], plain["path_length"], rtol=1e-4)
