"""The attack's arms (lab/attack/cem.py, rates.py, `shine attack --arms`): the cross-entropy arm
against i.i.d. sampling at equal budget on a toy objective of u, the budget accounting, the
exact interval and Fisher's test, CEMConfig's and --arms' bad values."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from shine_lab import attack
from shine_lab.attack import cem
from shine_sim import env

TARGET = jnp.array([0.85, 0.15])  # u of pedestrian 0's start (x, y): far in the prior's tail
RADIUS = 0.05  # the failure region: a square of side 0.1 in u around TARGET


@pytest.fixture(scope="module")
def box():
    return attack.make_box(env.make_scenarios("corridor", 0, 2, 4), "corridor",
                           attack.BoxConfig())


def _toy(u):
    d = jnp.max(jnp.abs(u[..., 0, :2] - TARGET), -1)
    return d, d < RADIUS


def _evaluate(u, found):
    d, hit = _toy(jnp.asarray(u))
    found = jnp.asarray(found)
    return jnp.where(found, d, jnp.inf), hit & found


def _iid(box, key, n):
    episode = jnp.asarray(np.arange(n) % box.lo.shape[0])
    draw = jax.jit(jax.vmap(lambda k, b: attack.sample_plausible(k, b, attack.BoxConfig())))
    u, ok = draw(jax.random.split(key, n), attack.take(box, episode))
    return int(jnp.sum(_toy(u)[1] & ok))


def test_cem_beats_iid_at_equal_budget_on_a_toy_failure_region(box):
    """At 400 evaluations on 2 slots (each candidate's validation counted), CEM moves its
    Gaussian into a small failure region in the prior's tail and finds many failures; i.i.d.
    draws of the same prior and plausibility rule at the same budget find (almost) none. The
    arm ends within one batch of the budget; the same key repeats it."""
    budget = 400
    config = attack.CEMConfig()
    out = attack.cem_loop(_evaluate, jax.random.PRNGKey(0), box, attack.BoxConfig(), config,
                          budget)
    iid = _iid(box, jax.random.PRNGKey(1), budget)
    assert out["candidates"] >= 10 and out["candidates"] >= 5 * max(iid, 1), (out, iid)
    assert out["evaluations"] == out["rollouts"] + out["candidates"]
    assert -2 <= out["unspent"] == budget - out["evaluations"] < 2
    assert out["population"] == attack.population_size(budget, 2, config) == 40
    assert out["best_score"][-1] < out["best_score"][0]
    for j in range(len(out["episode"])):  # every candidate is in the region
        assert bool(_toy(jnp.asarray(out["u"][j]))[1])
    again = attack.cem_loop(_evaluate, jax.random.PRNGKey(0), box, attack.BoxConfig(), config,
                            budget)
    np.testing.assert_array_equal(out["u"], again["u"])
    test = attack.fisher_exact(out["candidates"], out["evaluations"] - out["candidates"], iid,
                               budget - iid)
    assert test["p_greater"] < 0.01


def test_cem_update_elite_and_smoothing(box):
    """The update moves the mean towards the elite's mean by `smoothing`, the std to the elite's
    spread (floored at min_std x sigma); unevaluated and +inf samples are never elite; a slot
    without a finite score keeps its Gaussian."""
    config = attack.CEMConfig(elite_fraction=0.5, smoothing=0.5, min_std=0.0)
    state = cem.init_state(box)
    b, p, v = box.lo.shape
    u = jnp.broadcast_to(jnp.arange(4.0)[None, :, None, None] / 4, (b, 4, p, v))
    scores = jnp.array([[3.0, 0.0, 1.0, -5.0], [jnp.inf] * 4])
    evaluated = jnp.array([True, True, True, False])
    new = cem.update(state, u, scores, evaluated, box, config)
    # slot 0: evaluated 3, elite ceil(1.5) = 2: samples 1 and 2 (u 0.25, 0.5); sample 3 unpaid
    np.testing.assert_allclose(new.mean[0], 0.5 * 0.375 + 0.5 * box.u0[0], rtol=1e-6)
    np.testing.assert_allclose(new.std[0], 0.5 * 0.125 + 0.5 * box.sigma[0], rtol=1e-6)
    np.testing.assert_array_equal(new.mean[1], box.u0[1])
    np.testing.assert_array_equal(new.std[1], box.sigma[1])
    floor = cem.update(state, u, scores, evaluated, box,
                       attack.CEMConfig(smoothing=1.0, min_std=0.5, elite_fraction=0.1))
    np.testing.assert_allclose(floor.std[0], 0.5 * box.sigma[0], rtol=1e-6)


def test_budget_accounting_is_equal_across_arms(box):
    """The loop pays one evaluation per rollout and one per candidate and ends within one batch
    of slots of the budget, whatever the budget (over it only by the last batch's
    validations); with no candidates it uses the budget rounded down to whole batches."""
    never = lambda u, found: (jnp.ones(u.shape[0]), jnp.zeros(u.shape[0], bool))
    always = lambda u, found: (jnp.zeros(u.shape[0]), jnp.ones(u.shape[0], bool))
    config = attack.CEMConfig(iterations=3)
    for budget in (2, 41):
        out = attack.cem_loop(never, jax.random.PRNGKey(2), box, attack.BoxConfig(), config,
                              budget)
        assert out["evaluations"] == out["rollouts"] == budget - budget % 2
        full = attack.cem_loop(always, jax.random.PRNGKey(2), box, attack.BoxConfig(), config,
                               budget)
        assert full["evaluations"] == full["rollouts"] + full["candidates"]
        assert budget - 2 < full["evaluations"] <= budget + 2  # 2 slots, 2 validations
    assert attack.population_size(41, 2, config) == 10  # min_population; 41 // 6 = 6
    assert cem.expected_iterations(41, 2, config) == 2
    big = attack.CEMConfig(iterations=3, min_population=2)
    assert attack.population_size(41, 2, big) == 6 and cem.expected_iterations(41, 2, big) == 4


def test_exact_interval_and_fisher():
    """Clopper-Pearson and Fisher's exact test against hand values and scipy where present; the
    issue's "4 of 637 against 2 of 638" gives p = 0.45."""
    assert attack.clopper_pearson(0, 10) == (0.0, pytest.approx(0.3084971078, abs=1e-9))
    lo, hi = attack.clopper_pearson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.6915028922, abs=1e-9)
    assert attack.fisher_exact(4, 633, 2, 636)["p_two_sided"] == pytest.approx(0.4518, abs=1e-4)
    summary = attack.arm_summary(4, 637.2, (2, 638))
    assert summary["fisher_vs_iid"]["p_two_sided"] == pytest.approx(0.4518, abs=1e-3)
    assert summary["per_1000_exact_interval"][0] < summary["per_1000"] < \
        summary["per_1000_exact_interval"][1]
    stats = pytest.importorskip("scipy.stats")
    for t in [(10, 90, 1, 99), (0, 100, 5, 95), (50, 9950, 9, 9991), (3, 0, 0, 3)]:
        table = [[t[0], t[1]], [t[2], t[3]]]
        ours = attack.fisher_exact(*t)
        assert ours["p_two_sided"] == pytest.approx(stats.fisher_exact(table).pvalue,
                                                    rel=1e-6)
        assert ours["p_greater"] == pytest.approx(
            stats.fisher_exact(table, alternative="greater").pvalue, rel=1e-6)
    for k, n in [(4, 637), (50, 10000)]:
        ci = stats.binomtest(k, n).proportion_ci(method="exact")
        np.testing.assert_allclose(attack.clopper_pearson(k, n), (ci.low, ci.high), rtol=1e-7)


@pytest.mark.parametrize("kw", [dict(iterations=0), dict(elite_fraction=0.0),
                                dict(elite_fraction=1.5), dict(smoothing=0.0),
                                dict(smoothing=2.0), dict(min_std=-0.1), dict(tries=0),
                                dict(min_population=1)])
def test_cem_config_rejects_bad_values(kw):
    with pytest.raises(ValueError) as e:
        attack.CEMConfig(**kw)
    assert "attack.cem." in str(e.value) and "\n" not in str(e.value)


def test_arms_flag_and_settings(capsys):
    """--arms and --set attack.cem.* reach the tree; a bad arm or CEM value exits 2 with one
    line on stderr and no traceback."""
    import shine_cli
    from shine_cli import attack as cli
    from shine_cli import config

    args = shine_cli.build_parser().parse_args(
        ["attack", "--arms", "cem,iid", "--set", "attack.cem.elite_fraction=0.1"])
    tree = config.resolve(args, cli.base_tree(), values={"attack.arms": ("cem", "iid")})
    assert tree.attack.arms == ("cem", "iid") and tree.attack.cem.elite_fraction == 0.1
    for bad in (["--arms", "cem,foo"], ["--arms", "iid,iid"],
                ["--set", "attack.cem.smoothing=0"]):
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            shine_cli.main(["attack", *bad, "--print-config"])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "Traceback" not in err and "error" in err, err
    with pytest.raises(ValueError):
        attack.AttackConfig(arms=())


@pytest.mark.slow
def test_tiny_attack_runs_every_arm(tmp_path):
    """lmpcc on 2 corridor episodes, 2 gradient iterations of a 4-step rollout, validated on the
    kinematic plant over 40 steps: the three arms share the budget (the gradient arm's measured
    evaluations), each is in attack.json with its exact interval and Fisher p, and each arm's
    failures file is written; without the gradient arm the budget is episodes x steps."""
    from shine_cli import config

    tree = config.resolve_tree(config.bench_base(), values={
        "episodes": 2, "env.plant": "kinematic", "env.timeout_steps": 40})
    cfg = attack.AttackConfig(horizon=4, steps=2, restart_steps=1)
    ctx = attack.setup(tree, "lmpcc", cfg)
    attack.run(tree, planner="lmpcc", out=tmp_path, progress=False, log=lambda *a: None,
               prepared=ctx)
    doc = json.loads((tmp_path / "attack.json").read_text())
    arms = doc["arms"]
    budget = arms["budget"]
    assert budget == int(np.ceil(doc["accounting"]["evaluations_forward_equivalents"]))
    assert arms["iid"]["evaluations"] == budget == doc["accounting"]["iid_replays"]
    assert budget - 2 < arms["cem"]["evaluations"] <= budget + 2
    for name in ("gradient", "cem"):
        assert "fisher_vs_iid" in arms[name] and len(arms[name]["per_1000_exact_interval"]) == 2
    for name in ("failures.npz", "cem_failures.npz", "iid_failures.npz", "attack.json"):
        assert (tmp_path / name).is_file(), name
    assert doc["accounting"]["cem"]["rollouts"] + doc["accounting"]["cem"]["candidates"] == \
        arms["cem"]["evaluations"]
    out2 = tmp_path / "no_gradient"
    ctx2 = attack.setup(tree, "lmpcc", attack.AttackConfig(horizon=4, steps=2,
                                                          arms=("iid", "cem")))
    doc2 = attack.run(tree, planner="lmpcc", out=out2, progress=False, log=lambda *a: None,
                      prepared=ctx2)
    assert doc2["arms"]["budget"] == 4 and "gradient" not in doc2["arms"]
    assert not (out2 / "failures.npz").exists() and (out2 / "cem_failures.npz").is_file()
