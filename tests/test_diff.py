"""The differentiable closed loop (shine_lab.diff) and the commands built on it (tune,
sensitivity): gradients against central differences, determinism, one-line errors."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_lab import diff
from shine_sim import env, scenarios
from shine_sim.evaluation import bench

STEPS = 30


def _head_on_batch():
    """The head-on scene with the pedestrian 4 m ahead (an encounter within STEPS periods),
    as a batch of one."""
    sc = scenarios.head_on_switch()
    sc = sc.replace(crowd=sc.crowd.replace(positions=sc.crowd.positions.at[0, 0].set(4.0)))
    return jax.tree.map(lambda x: x[None], sc)


@pytest.fixture(scope="module")
def loop64():
    """(objective, theta, scenarios, keys) of a converged-solver LMPCC loop in float64."""
    with jax.enable_x64(True):
        cfg = bench.planner_config("lmpcc")
        cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(
            cfg.mpc, outer_iterations=40, early_stop_rtol=1e-12))
        names = diff.resolve_names("mpc.w_goal,mpc.w_omega,crowd.strength,crowd.range", cfg)
        f = diff.make_objective(planner_config=cfg, params=None, env_config=env.EnvConfig(),
                                diff=diff.DiffConfig(steps=STEPS, window=0, float64=True))
        theta = diff.initial_theta(names, cfg, env.EnvConfig())
        yield f, theta, _head_on_batch(), jax.random.split(jax.random.PRNGKey(0), 1)


@pytest.fixture(scope="module")
def loop64_jit(loop64):
    """jit(objective) of loop64: one compile for the value and the terms (call it in x64)."""
    return jax.jit(loop64[0])


def test_closed_loop_derivative_matches_central_differences(loop64, loop64_jit):
    """Forward mode along a direction of all four parameters against a central difference;
    the same call twice gives the same numbers, bit for bit, and the jvp's primal is the
    objective's value (another compiled program: equal up to float64 rounding)."""
    f, theta, sc, keys = loop64
    with jax.enable_x64(True):
        value = lambda th: loop64_jit(th, sc, keys)[0]  # noqa: E731
        direction = {n: jnp.asarray(d, jnp.float32) for n, d in
                     zip(theta, (1.0, -0.7, 0.5, 0.8), strict=True)}
        jvp = jax.jit(lambda th, d: jax.jvp(lambda t: f(t, sc, keys)[0], (th,), (d,)))
        v0, tangent = jvp(theta, direction)
        h = 1e-3
        shifted = lambda s: {n: theta[n] + s * h * direction[n] for n in theta}
        fd = (value(shifted(1.0)) - value(shifted(-1.0))) / (2 * h)
        assert abs(float(tangent) - float(fd)) <= 0.05 * abs(float(fd)), (tangent, fd)
        assert abs(float(fd)) > 1e-3  # the encounter makes the objective move
        v1, t1 = jvp(theta, direction)
        assert (float(v0), float(tangent)) == (float(v1), float(t1))
        assert float(value(theta)) == pytest.approx(float(v0), rel=1e-12, abs=1e-15)


def test_terms_are_finite_and_sensible(loop64, loop64_jit):
    f, theta, sc, keys = loop64
    with jax.enable_x64(True):
        _, terms = loop64_jit(theta, sc, keys)
    for name, v in dataclasses.asdict(terms).items():
        assert bool(jnp.all(jnp.isfinite(jnp.asarray(v, float)))), name
    assert float(terms.margin[0]) <= float(terms.min_clearance[0]) + 1e-9  # soft-min <= min
    assert float(terms.progress[0]) > 0.5  # the robot drives toward the goal


@pytest.mark.slow
def test_truncation_changes_gradient_not_value():
    cfg = bench.planner_config("lmpcc")
    names = ("crowd.strength",)
    sc, keys = _head_on_batch(), jax.random.split(jax.random.PRNGKey(0), 1)
    theta = diff.initial_theta(names, cfg, env.EnvConfig())
    out = {}
    for window in (0, 5):
        f = diff.make_objective(planner_config=cfg, params=None, env_config=env.EnvConfig(),
                                diff=diff.DiffConfig(steps=12, window=window))
        out[window] = jax.jit(jax.value_and_grad(lambda th, f=f: f(th, sc, keys)[0]))(theta)
    assert float(out[0][0]) == float(out[5][0])
    assert np.isfinite(float(out[5][1]["crowd.strength"]))


def test_parameter_names():
    cfg = bench.planner_config("shine")
    assert diff.resolve_names("mpc.weights,consistency", cfg) == (
        "mpc.w_a", "mpc.w_omega", "mpc.w_goal", "consistency")
    assert diff.resolve_names("pedestrian_margin,v_max", cfg) == ("pedestrian_margin", "v_max")
    with pytest.raises(ValueError, match="unknown parameter 'mpc.w_foo'"):
        diff.resolve_names("mpc.w_foo", cfg)
    with pytest.raises(ValueError, match="log space"):
        diff.resolve_names("mpc.w_contour", cfg)  # 0 by default
    with pytest.raises(ValueError, match="no parameters"):
        diff.resolve_names(" , ", cfg)
    theta = diff.initial_theta(("mpc.w_goal", "crowd.strength"), cfg, env.EnvConfig())
    assert diff.config_overrides(theta) == pytest.approx(
        {"planner.mpc.w_goal": 2.0, "env.social_force.strength": 3.0})


@pytest.mark.parametrize("argv, code, needle", [
    (["tune", "--params", "mpc.w_foo"], 1, "unknown parameter"),
    (["tune", "--params", "crowd.strength"], 1, "would change the crowd"),
    (["tune", "--set", "tune.stepz=3"], 2, "unknown config key 'tune.stepz'"),
    (["tune", "--set", "tune.fd_step=-1"], 2, "fd_step"),
    (["tune", "--set", "tune.estimator=magic"], 2, "tune.estimator"),
    (["tune", "--set", "diff.objective=fastest"], 2, "diff.objective"),
    (["sensitivity", "--params", "consistency,mpc.w_lag"], 1, "log space"),
    (["sensitivity", "--set", "diff.window=-2"], 2, "diff.window"),
])
def test_bad_flags_are_one_line_errors(argv, code, needle):
    r = subprocess.run([sys.executable, "-m", "shine_cli", *argv], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == code, r.stderr
    assert needle in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


class _Terms:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_sensitivity_flags_non_finite_forward_derivatives():
    """An episode whose forward-mode derivative is NaN (sqrt at 0) is listed and left out of
    the mean; the entry is flagged, and the report carries no NaN."""
    from shine_lab import sensitivity

    def f(theta, scenarios, keys):
        p = jnp.exp(theta["x"])
        terms = _Terms(margin=p * jnp.array([1.0, 3.0]),
                       jerk=jnp.sqrt(p * jnp.array([0.0, 1.0])),  # d/dx is NaN in episode 0
                       time_to_goal=jnp.array([2.0, 2.0]) + 0.0 * p)
        return jnp.mean(terms.margin), terms

    table = sensitivity.elasticities(f, {"x": jnp.zeros(())}, None, None,
                                     sensitivity.SensitivityConfig())
    m, j = table["x"]["margin"], table["x"]["jerk"]
    assert m["non_finite_episodes"] == [] and m["smooth"]
    assert m["forward"] == pytest.approx(2.0) and m["central"] == pytest.approx(2.0, rel=1e-3)
    assert j["non_finite_episodes"] == [0] and not j["smooth"]
    assert j["forward"] == pytest.approx(0.5) and np.isfinite(j["elasticity_forward"])


def test_sensitivity_differentiates_the_whole_episode(monkeypatch, tmp_path):
    """`shine sensitivity` runs with diff.window = 0 whatever the config says: a truncated
    window would make the forward derivative a different quantity from the central one."""
    from shine_cli import config
    from shine_lab import sensitivity

    seen = {}

    class Stop(Exception):
        pass

    def fake(**kw):
        seen.update(kw)
        raise Stop

    monkeypatch.setattr(diff, "make_objective", fake)
    tree = config.resolve_tree(config.bench_base(), values={
        "planner.kind": "lmpcc", "episodes": 1, "diff.window": 7})
    assert tree.diff.window == 7
    with pytest.raises(Stop):
        sensitivity.sensitivity(tree, out=tmp_path)
    assert seen["diff"].window == 0 and seen["diff"].steps == tree.diff.steps



def test_sensitivity_counts_the_discrete_events_between_its_two_runs():
    """event_counts: class changes, active-set changes and fallbacks where the runs at
    theta - eps and theta + eps differ, over the steps both simulated, per episode."""
    from shine_lab import sensitivity

    def g(theta, scenarios, keys):  # traced under jit: choose with jnp.where
        up = theta["x"] > 0
        # two episodes of four steps; episode 1 ends after step 2 in both runs
        running = jnp.array([[1, 1, 1, 1], [1, 1, 0, 0]], bool)
        cls = jnp.where(up, jnp.array([[0, 1, 1, 1], [2, 2, 2, 2]]),
                        jnp.array([[0, 0, 1, 1], [2, 2, 0, 0]]))
        marks = np.zeros((2, 4, 3), bool)
        marks[0, 3, 1] = marks[1, 3, 0] = True  # episode 1's step 3 did not run
        active = jnp.where(up, jnp.asarray(marks), False)
        fallback = jnp.zeros((2, 4), bool).at[1, 0].set(~up)
        return {"class_index": cls, "active_set": active, "fallback": fallback,
                "running": running}

    ev = sensitivity.event_counts(g, {"x": jnp.zeros(())}, None, None,
                                  sensitivity.SensitivityConfig())["x"]
    assert ev["class_changes"] == {"per_episode": 0.5, "episodes_with_any": 0.5, "n": 2}
    assert ev["active_set_changes"]["per_episode"] == 0.5
    assert ev["fallbacks"] == {"per_episode": 0.5, "episodes_with_any": 0.5, "n": 2}
