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


@pytest.mark.slow  # 21 s of CI; run with -m slow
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


def test_tune_estimator_is_a_config_choice_and_mixed_falls_back_at_a_jump():
    """tune.estimator is reachable by --set and checked; _Problem.gradient's "mixed" keeps the
    pathwise gradient on a smooth objective and takes the smoothed one across a jump (a toy
    objective in place of the closed loop), each at its stated cost."""
    import jax.numpy as jnp

    from shine_cli import config
    from shine_jax.overrides import ConfigError
    from shine_lab import estimators, tune

    assert tune.ESTIMATORS == estimators.ESTIMATORS
    tree = config.resolve_tree(config.bench_base(), assignments=["tune.estimator=mixed",
                                                                 "tune.smoothing_samples=256",
                                                                 "tune.smoothing_sigma=0.3"])
    assert tree.tune.estimator == "mixed" and config.TuneConfig().estimator == "pathwise"
    with pytest.raises(ConfigError, match="tune.estimator"):
        config.resolve_tree(config.bench_base(), assignments=["tune.estimator=magic"])

    def make(objective):
        problem = object.__new__(tune._Problem)
        problem.tree, problem.names = tree, ("x",)
        problem.smooth, problem.rough, problem.backward_cost = ["x"], [], 1.0
        problem.f = lambda th, s, k: (objective(th["x"]), None)
        problem.value_and_grad = lambda sm, rest, s, k: (
            (objective(sm["x"]), None), {"x": jax.grad(objective)(sm["x"])})
        problem.smoothed = lambda th, s, k, key: estimators.smoothed_gradient(
            lambda t, _k: objective(t["x"]), th, key, sigma=0.3, samples=256)
        return problem

    theta, key = {"x": jnp.asarray(-0.1)}, jax.random.PRNGKey(3)
    jump = make(lambda x: -0.1 * x + jnp.where(x > 0.0, 1.0, 0.0))
    _, _, g, cost, info = jump.gradient(theta, None, None, 0.1, estimator="mixed", key=key)
    assert not info["pathwise_kept"] and float(g["x"]) > 0.5 and cost == 1.0 + 512
    _, _, g, cost, info = jump.gradient(theta, None, None, 0.1, estimator="pathwise", key=key)
    assert float(g["x"]) == pytest.approx(-0.1) and cost == 1.0
    smooth = make(lambda x: (x - 1.0) ** 2)
    _, _, g, _, info = smooth.gradient(theta, None, None, 0.1, estimator="mixed", key=key)
    assert info["pathwise_kept"] and float(g["x"]) == pytest.approx(-2.2)
    _, _, g, cost, _ = smooth.gradient(theta, None, None, 0.1, estimator="smoothed", key=key)
    assert float(g["x"]) == pytest.approx(-2.2, rel=0.2) and cost == 1.0 + 512


def test_gradient_free_arms_spend_at_most_the_budget_and_keep_the_bound():
    """The (1+1)-ES and CMA-ES on a toy objective whose optimum lies beyond the speed limit's
    bound (log 2.0): both spend at most the budget in forward-equivalents, improve on the
    start, and return a speed limit at most the bound."""
    import jax.numpy as jnp

    from shine_lab import gradient_free, tune

    target = {"v_max": np.log(3.0), "pedestrian_margin": np.log(0.2)}

    class Toy:
        bounds = {"v_max": 2.0}

        @staticmethod
        def batch(seed, n):
            return None, None

        @staticmethod
        def f(theta, scenarios, keys):
            return sum((theta[n] - target[n]) ** 2 for n in theta), {}

    theta0 = {"v_max": jnp.log(jnp.float32(1.5)), "pedestrian_margin": jnp.log(jnp.float32(0.1))}
    cfg = tune.TuneConfig(random_scale=0.2)
    start = float(Toy.f(theta0, None, None)[0])
    for run in (gradient_free.run_es, gradient_free.run_cma):
        out = run(Toy, theta0, cfg, 60.0)
        assert 0 < out["cost_forward_equivalents"] <= 60.0
        assert float(Toy.f(out["theta"], None, None)[0]) < start
        assert float(jnp.exp(out["theta"]["v_max"])) <= 2.0 + 1e-5
        assert all(h["theta"]["v_max"] <= 2.0 + 1e-5 for h in out["history"])


def test_tune_compare_bad_input_is_one_line(tmp_path, capsys):
    from benchmarks import tune_compare

    assert tune_compare.main([str(tmp_path / "none.json"), "--out", str(tmp_path / "o.json")]) == 2
    (tmp_path / "bad.json").write_text("{")
    assert tune_compare.main([str(tmp_path / "bad.json"), "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("tune_compare: ") for line in err)
    assert not (tmp_path / "o.json").exists()
