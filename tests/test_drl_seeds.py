"""Several DRL seeds in one program (shine_train.drl.train_seeds), `shine train-drl --seeds`, the
ship rule and `python -m benchmarks.drl_seeds` (issue 38 item 4)."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from benchmarks import drl_seeds, report
from shine_cli import main
from shine_sim.baselines import drl
from shine_train import drl as drl_train

SMOKE = drl_train.DRLTrainConfig.smoke(episodes=16)  # 2 rounds: warm-up, then 32 updates
POLICY = drl.DRLConfig()


def _rates(ev):
    return {k: ev[k] for k in ("success_rate", "collision_rate", "timeout_rate", "episode",
                               "gradient_steps")}


@pytest.mark.slow  # 34 s of the CI budget (two smoke trainings); run with -m slow
def test_train_seeds_matches_train_per_seed(tmp_path):
    runs = drl_train.train_seeds(POLICY, SMOKE, (1, 0), out_dir=tmp_path, progress=False,
                                 log=lambda s: 0, record={"command": "test"})
    for seed, (params, meta) in zip((1, 0), runs, strict=True):
        alone, alone_meta = drl_train.train(POLICY, dataclasses.replace(SMOKE, seed=seed),
                                            progress=False, log=lambda s: 0)
        assert meta["seed"] == meta["drl_train"]["seed"] == seed
        assert meta["env_steps"] == alone_meta["env_steps"]  # the same episodes
        assert [_rates(e) for e in meta["history"]] == [_rates(e)
                                                        for e in alone_meta["history"]]
        # the untrained evaluation is the same computation; after updates, reassociation only
        assert meta["history"][0]["return"] == alone_meta["history"][0]["return"]
        assert meta["history"][-1]["return"] == pytest.approx(
            alone_meta["history"][-1]["return"], abs=1e-3)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(alone), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-3)
        loaded, _, saved = drl.load(drl_train.seed_checkpoint(tmp_path, seed))
        assert saved["history"] == meta["history"] and saved["drl_train"]["seed"] == seed
    doc = json.loads((tmp_path / drl_train.SEEDS_FILE).read_text())
    assert doc["complete"] and doc["seeds"] == [1, 0] and doc["command"] == "test"
    assert doc["runs"]["0"]["final"] == runs[1][1]["history"][-1]
    # different seeds are different runs
    assert not np.allclose(ravel(runs[0][0]), ravel(runs[1][0]))


def ravel(params):
    return np.concatenate([np.asarray(x).ravel() for x in jax.tree.leaves(params)])


@pytest.mark.parametrize("seeds", [[], [0, 0], [-1], [1.5], ["a"], [True]])
def test_check_seeds_rejects(seeds):
    with pytest.raises(ValueError, match="seeds"):
        drl_train.check_seeds(seeds)


@pytest.mark.parametrize("text, words", [("", "expected"), ("0,,2", "expected"),
                                         ("0,-1", ">= 0"), ("1,1", "repeat"),
                                         ("0,x", "not an integer"), ("2.5", "not an integer")])
def test_train_drl_bad_seeds_are_one_line(capsys, text, words):
    try:
        code = main(["train-drl", "--quick", f"--seeds={text}", "--out", "/nonexistent/x"])
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, lines
    assert lines[0].startswith("shine train-drl: error: --seeds") and words in lines[0], lines


def _row(train_success, train_collision, seed, corridor=(0.5, 0.6)):
    crowd = lambda s: {"n": 100, "success": s, "success_ci95": [s - 0.1, s + 0.1],  # noqa: E731
                       "collision": 0.1, "collision_ci95": [0.05, 0.2], "timeout": 0.9 - s,
                       "time_to_goal": 20.0, "time_to_goal_ci95": [19.0, 21.0]}
    return {"seed": seed, "checkpoint": f"drl_seed{seed}.msgpack",
            "training_final": {"success_rate": train_success, "collision_rate": train_collision},
            "crowds": {"reference": crowd(corridor[0]), "calibrated": crowd(corridor[1])}}


def test_ship_rule_never_looks_at_the_corridor():
    # seed2 is best in the corridor, seed1 in training: the rule picks seed1
    rows = {"seed0": _row(0.80, 0.10, 0), "seed1": _row(0.90, 0.08, 1),
            "seed2": _row(0.85, 0.05, 2, corridor=(0.99, 0.99)), "shipped": _row(0.88, 0.11, 0)}
    d = drl_seeds.decide(rows)
    assert d["pick"] == "seed1" and d["pick_seed"] == 1 and d["differs_from_shipped"]
    # ties on success: the lower collision; then the shipped weights; then the lower seed
    pick = drl_seeds.ship_rule
    assert pick({"seed0": {"success_rate": 0.9, "collision_rate": 0.1, "seed": 0},
                 "seed3": {"success_rate": 0.9, "collision_rate": 0.05, "seed": 3}}) == "seed3"
    tie = {"success_rate": 0.9, "collision_rate": 0.1}
    assert pick({"seed1": tie | {"seed": 1}, "shipped": tie | {"seed": 0}}) == "shipped"
    assert pick({"seed4": tie | {"seed": 4}, "seed2": tie | {"seed": 2}}) == "seed2"
    with pytest.raises(ValueError, match="no checkpoint"):
        pick({})
    # with the evaluation's n a difference inside the Wilson intervals is a tie (the GPU run of
    # 2026-12-24: 0.91 against 0.88 on 100 episodes each, collisions 0.09 against 0.11)
    run = {"seed0": (0.86, 0.07, 0), "seed1": (0.91, 0.09, 1), "seed2": (0.08, 0.05, 2),
           "shipped": (0.88, 0.11, None)}
    cand = {k: {"success_rate": s, "collision_rate": c, "seed": sd, "n": 100}
            for k, (s, c, sd) in run.items()}
    assert pick(cand) == "shipped"
    assert pick({k: v | {"n": None} for k, v in cand.items()}) == "seed1"  # exact rates
    # a seed far ahead wins; seed2 is beaten on success and out before collisions count
    assert pick(cand | {"seed3": {"success_rate": 0.99, "collision_rate": 0.01, "seed": 3,
                                  "n": 100}}) == "seed3"
    # success tied, collisions apart: the fewer collisions, even over the shipped weights
    assert pick({"seed5": {"success_rate": 0.90, "collision_rate": 0.01, "seed": 5, "n": 200},
                 "shipped": {"success_rate": 0.88, "collision_rate": 0.12, "seed": 0,
                             "n": 200}}) == "seed5"
    # the spread leaves the shipped weights out; [0.4, 0.6] and [0.89, 1.09] do not overlap
    sp = drl_seeds.spread(rows, "reference")
    assert sp["n_seeds"] == 3 and sp["max_at"] == "seed2" and sp["min"] == 0.5
    assert sp["overlap"] is False and sp["range"] == pytest.approx(0.49)


def test_drl_seeds_table():
    rows = {"seed0": _row(0.80, 0.10, 0), "shipped": _row(0.88, 0.11, 0)}
    rows["seed0"]["crowds"]["reference"]["time_to_goal"] = None  # no success: null in JSON
    doc = {"crowds": ["reference", "calibrated"], "rows": rows, "device": "H100",
           "paired": {"reference": {"seed0": {"both": 40, "only_shipped": 5, "only_other": 3,
                                              "neither": 52, "mcnemar_p": 0.73}}},
           "spread": {c: drl_seeds.spread(rows, c) for c in ("reference", "calibrated")},
           "ship": drl_seeds.decide(rows)}
    text = drl_seeds.markdown(doc)
    assert "| seed0 | 0.80 / 0.10 | reference | 100 | 0.500 [0.400, 0.600] |" in text
    assert "3 / 5, p = 0.73" in text and "ship rule" in text and "shipped (the shipped" in text
    _, table_rows, _ = report.render_drl_seeds(doc, {"id": "drl-seeds"})  # the file renders
    assert {r[0] for r in table_rows} >= {"drl-seeds-shipped-calibrated",
                                          "drl-seeds-spread-reference"}


@pytest.mark.slow  # the whole command at --quick (12 s); its pieces are tested above
def test_drl_seeds_quick_on_a_tiny_checkpoint(tmp_path, monkeypatch, capsys):
    """The whole script on one untrained checkpoint in one crowd (one compile; the shipped
    weights left out): the file, the rule's pick and the table."""
    params = drl.init_params(jax.random.PRNGKey(0), POLICY)
    meta = {"discount": POLICY.discount(1.0), "episodes": 8, "gradient_steps": 0,
            "drl_train": {"seed": 3},
            "history": [{"success_rate": 0.25, "collision_rate": 0.5, "timeout_rate": 0.25,
                         "return": 0.1, "episode": 8}]}
    drl.save(tmp_path / "drl_seed3.msgpack", params, POLICY, meta=meta)
    (tmp_path / "drl_seedX.msgpack").write_text("not one of ours")  # ignored by name
    monkeypatch.setattr(drl_seeds, "CROWDS", ("calibrated",))
    assert drl_seeds.main(["--dir", str(tmp_path), "--quick", "--no-shipped",
                           "--episodes", "2"]) == 0
    doc = json.loads((tmp_path / drl_seeds.RESULT_FILE).read_text())
    row = doc["rows"]["seed3"]
    assert row["seed"] == 3 and row["crowds"]["calibrated"]["n"] == 2
    assert doc["ship"]["pick"] == "seed3" and doc["ship"]["differs_from_shipped"]
    from shine_sim import social_force as sf

    assert doc["calibrated_social_force"]["strength"] == sf.CALIBRATED["strength"]
    assert doc["calibrated_walking_speed"]["speed_mean"] == 1.2 and doc["device"]
    assert "| seed3 | 0.25 / 0.50 | calibrated | 2 |" in capsys.readouterr().out
    assert drl_seeds.main(["--dir", str(tmp_path / "none"), "--no-shipped", "--quick"]) == 2
