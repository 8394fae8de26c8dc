"""`shine attack`'s objectives and its until-failures rounds (lab/attack/search.py
``objective_score``, lab/attack/rounds.py, rates.verdict): the objectives on hand-made rows, the
rounds loop on a toy arm (stops at the target, else at the budget, writes after every round),
the target's verdict, the rate ratio's exact interval, the arms at equal budget in rounds on a
tiny box, a bad objective or flag as one line."""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from shine_lab import attack
from shine_lab.attack import rates, rounds
from shine_sim import env
from shine_sim.evaluation import stats

ENV = env.EnvConfig()  # collision distance 0.525 m


def _rows(clearance_at, *, steps=6, speed=1.0):
    """An episode of `steps` steps: the robot at the origin moving at `speed`, one pedestrian
    on the x axis at clearance_at[t] (m) from the robot's disc at row t + 1 (10 m at row 0)."""
    s = steps
    pose = jnp.zeros((s + 1, 3))
    vel = jnp.zeros((s + 1, 2)).at[:, 0].set(speed)
    d = jnp.concatenate([jnp.array([10.0]), jnp.asarray(clearance_at, jnp.float32)])
    peds = jnp.stack([d + ENV.collision_distance, jnp.zeros_like(d)], -1)[:, None, :]
    active = jnp.ones((s + 1,), bool)
    return (pose, vel, peds, active, jnp.asarray(False), jnp.asarray(False))


def _events(steps=6, fallback_at=None, violation=None):
    fb = np.zeros((steps,), bool)
    if fallback_at is not None:
        fb[fallback_at] = True
    v = np.full((steps,), -0.002, np.float32) if violation is None else np.asarray(violation)
    return {"fallback": jnp.asarray(fb), "max_violation": jnp.asarray(v, jnp.float32),
            "running": jnp.ones((steps,), bool)}


def _score(objective, rows, events, **kw):
    cfg = attack.AttackConfig(objective=objective, **kw)
    return float(attack.objective_score(rows, events, jnp.ones((1,), bool), ENV, cfg))


def test_objectives_on_hand_made_rows():
    """margin: the hard moving clearance (0 at a contact with a moving robot). brake: an
    episode whose planner fell back near a pedestrian scores below the same episode without
    a brake (which is brake_offset above its moving clearance), and the brake's score is the
    moving clearance from the first brake on. slack: equal to margin while every plan was
    feasible, lower by slack_weight x the summed positive violations otherwise."""
    clear = [2.0, 1.0, 0.2, 0.4, 0.8, 1.5]  # closest at row 3 (step 2)
    rows = _rows(clear)
    quiet, braked = _events(), _events(fallback_at=2)
    m = _score("margin", rows, quiet)
    assert m == pytest.approx(0.2, abs=1e-4)  # moving at 1 m/s: the slow term is ~0
    assert _score("margin", rows, braked) == pytest.approx(m)  # margin ignores the events
    no_brake = _score("brake", rows, quiet)
    with_brake = _score("brake", rows, braked)
    assert no_brake == pytest.approx(m + 1.0, abs=1e-4)
    assert with_brake == pytest.approx(0.2, abs=1e-4) and with_brake < no_brake
    # A brake after the closest approach sees only the rows from it on (0.8 m at row 5).
    assert _score("brake", rows, _events(fallback_at=4)) == pytest.approx(0.8, abs=1e-4)
    # The brake near a pedestrian is worse for the planner than a close pass without one.
    closer_no_brake = _score("brake", _rows([2.0, 1.0, 0.1, 0.4, 0.8, 1.5]), quiet)
    assert with_brake < closer_no_brake
    # A contact with a moving robot after the brake scores 0.
    contact = _rows([2.0, 1.0, 0.3, 0.0, 0.8, 1.5])
    assert _score("brake", contact, braked) == pytest.approx(0.0, abs=1e-4)
    # slack: feasible plans (violation <= 0) change nothing; violations lower the score.
    assert _score("slack", rows, quiet) == pytest.approx(m)
    viol = _events(violation=[0.0, 0.05, 0.1, -0.01, 0.0, 0.0])
    assert _score("slack", rows, viol) == pytest.approx(m - 0.15, abs=1e-4)
    assert _score("slack", rows, viol, slack_weight=2.0) == pytest.approx(m - 0.3, abs=1e-4)
    # A slow robot's clearance counts more (collisions with a stopped robot do not count).
    assert _score("margin", _rows(clear, speed=0.0), quiet) > m + 0.2


@pytest.mark.parametrize("kw", [dict(objective="energy"), dict(objective=""),
                                dict(slack_weight=-1.0), dict(brake_offset=float("nan"))])
def test_bad_objective_settings_are_one_line(kw):
    with pytest.raises(ValueError) as e:
        attack.AttackConfig(**kw)
    assert "attack." in str(e.value) and "\n" not in str(e.value)


def test_bad_objective_and_flags_on_the_command_line(capsys):
    """--objective / --set attack.objective with an unknown name and --until-failures without
    --max-evaluations: one line on stderr, exit 2, no traceback."""
    import shine_cli

    for argv in (["attack", "--objective", "energy", "--print-config"],
                 ["attack", "--set", "attack.objective=energy", "--print-config"],
                 ["attack", "--until-failures", "5"]):
        capsys.readouterr()
        try:
            code = shine_cli.main(argv)
        except SystemExit as e:
            code = e.code
        assert code == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "Traceback" not in err and "error" in err, err
    args = shine_cli.build_parser().parse_args(["attack", "--objective", "brake"])
    from shine_cli import attack as cli
    from shine_cli import config

    tree = config.resolve(args, cli.base_tree(), values={"attack.objective": "brake"})
    assert tree.attack.objective == "brake"


def _toy_round(per_round, budget=100):
    calls = []

    def run_round(r):
        calls.append(r)
        return {"budget": budget, "failures": {a: k for a, k in per_round.items()}}

    return run_round, calls


def test_rounds_stop_at_the_target(tmp_path):
    """Every arm at 3, 5 and 4 failures a round: 50 each is reached after 17 rounds (the
    slowest arm decides); attack.json-like status written after every round, "running" until
    the last, which says "target"."""
    from shine_sim.evaluation.reports import write_json

    run_round, calls = _toy_round({"gradient": 5, "cem": 4, "iid": 3})
    seen = []

    def write(status):
        write_json(status, tmp_path / "attack.json")
        seen.append(json.loads((tmp_path / "attack.json").read_text()))

    status = rounds.rounds_loop(run_round, target=50, max_evaluations=10**6, write=write)
    assert calls == list(range(17)) and len(seen) == 17
    assert [s["rounds"] for s in seen] == list(range(1, 18))
    assert all(s["stopped"] == "running" for s in seen[:-1]) and seen[-1]["stopped"] == "target"
    assert status["failures"] == {"gradient": 85, "cem": 68, "iid": 51}
    assert status["spent"] == 1700 and seen[5]["failures"]["iid"] == 18


def test_rounds_stop_at_the_budget():
    """No arm reaches the target: rounds run while the spent budget plus the last round's fits
    max_evaluations (3 rounds of 100 within 350); the first round always runs; without a
    target or budget, one round; bad values are one line."""
    run_round, calls = _toy_round({"gradient": 0, "iid": 1})
    status = rounds.rounds_loop(run_round, target=50, max_evaluations=350)
    assert calls == [0, 1, 2] and status["stopped"] == "budget" and status["spent"] == 300
    run_round, calls = _toy_round({"iid": 0})
    assert rounds.rounds_loop(run_round, target=5, max_evaluations=10)["rounds"] == 1
    run_round, calls = _toy_round({"iid": 0})
    assert rounds.rounds_loop(run_round)["stopped"] == "rounds" and calls == [0]
    for kw in (dict(target=0), dict(max_evaluations=0)):
        with pytest.raises(ValueError) as e:
            rounds.rounds_loop(run_round, **kw)
        assert "\n" not in str(e.value)


def test_rate_ratio_interval_and_verdict():
    """The rate ratio's exact conditional interval covers the point ratio and is wide at small
    counts; the verdict needs the 5x ratio, Fisher p < 0.01 and two patterns meeting both."""
    r, (lo, hi) = stats.rate_ratio_interval(40, 10000, 5, 10000)
    assert r == pytest.approx(8.0) and 3.0 < lo < 8.0 < hi < 30.0
    r, (lo, hi) = stats.rate_ratio_interval(4, 637, 2, 638)
    assert lo < 1.0 < hi  # the measured CPU run: no evidence
    assert stats.rate_ratio_interval(3, 100, 0, 100)[1][1] == math.inf
    assert math.isnan(stats.rate_ratio_interval(0, 100, 0, 100)[0])

    def found(patterns):
        return {"pattern": np.asarray(patterns, int)}

    iid_f = found([0] * 2 + [1] * 1)
    strong = found([0] * 30 + [1] * 25)
    one = found([0] * 60)
    for arm_f, met, n_met in ((strong, True, 2), (one, False, 1)):
        k = len(arm_f["pattern"])
        doc = rates.arm_summary(k, 10000, (3, 10000))
        cmp = rates.compare(arm_f, 10000, iid_f, 10000)
        v = rates.verdict("cem", doc, cmp)
        assert v["met"] is met and len(v["patterns_met"]) == n_met, v
        assert v["overall"] and "\n" not in v["line"] and ("MET" in v["line"]) is met
        assert doc["ratio_vs_iid_interval"][0] < doc["ratio_vs_iid"] < \
            doc["ratio_vs_iid_interval"][1]
    weak = rates.verdict("gradient", rates.arm_summary(4, 637, (2, 638)),
                         rates.compare(found([0] * 4), 637, found([0] * 2), 638))
    assert weak["met"] is False and not weak["overall"]


@pytest.mark.slow
def test_tiny_rounds_keep_the_arms_at_equal_budget(tmp_path):
    """lmpcc on 2 corridor episodes, 1 gradient iteration of a 4-step rollout per round, the
    "brake" objective, validated on the kinematic plant over 30 steps, until 50 failures or 30
    evaluations: several rounds run; after them the i.i.d. arm has exactly the rounds' budget,
    the CEM arm is within one batch of it, the gradient arm's evaluations are the budget up to
    rounding; attack.json has the rounds, the verdict per search arm and the objective; the
    failures files load (and replay with `shine bench --scenarios` where not empty)."""
    import shine_cli
    from shine_cli import config

    tree = config.resolve_tree(config.bench_base(), values={
        "episodes": 2, "env.plant": "kinematic", "env.timeout_steps": 30})
    cfg = attack.AttackConfig(horizon=4, steps=1, restart_steps=1, objective="brake")
    ctx = attack.setup(tree, "lmpcc", cfg)
    doc = attack.run(tree, planner="lmpcc", out=tmp_path, progress=False, log=lambda *a: None,
                     prepared=ctx, until_failures=50, max_evaluations=30)
    st = doc["rounds"]
    assert st["rounds"] >= 2 and st["stopped"] == "budget" and st["spent"] <= 30 + 10
    arms, budget = doc["arms"], doc["arms"]["budget"]
    assert budget == st["spent"] == sum(r["budget"] for r in st["per_round"])
    assert arms["iid"]["evaluations"] == budget
    assert budget - 2 < arms["cem"]["evaluations"] <= budget + 2
    assert budget - st["rounds"] <= arms["gradient"]["evaluations"] <= budget
    assert set(doc["verdict"]) == {"gradient", "cem"} and doc["run"]["objective"] == "brake"
    assert doc["accounting"]["iterations"] == st["rounds"]
    on_disk = json.loads((tmp_path / "attack.json").read_text())
    assert on_disk["rounds"]["rounds"] == st["rounds"]
    for name in ("failures.npz", "cem_failures.npz", "iid_failures.npz"):
        sc = attack.load_failures(tmp_path / name)
        n = int(sc.crowd.mask.shape[0])
        assert n == arms[{"failures.npz": "gradient", "cem_failures.npz": "cem",
                          "iid_failures.npz": "iid"}[name]]["failures"]
        if n:
            assert shine_cli.main(["bench", "--planners", "lmpcc", "--scenarios",
                                   str(tmp_path / name), "--set", "env.plant=kinematic",
                                   "--set", "env.timeout_steps=30",
                                   "--out", str(tmp_path / f"replay_{name}")]) == 0
