"""Training and Table I on a slice of a real scene: the loss goes down, the CLI runs end to end."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from shine_cli import main
from shine_jax import checkpoint, network
from shine_train import candidates as cand
from shine_train import eth_ucy, evaluate, fit, problems

TABLE1_KEYS = ("J_len", "J_acc", "J_mix", "J_theta", "H0_rule", "fewest_flips",
               "J_theta_len_errors", "n_len_errors", "n_not_h0", "n", "selectors")


@pytest.fixture(scope="module")
def zara_slice(data_dir):
    rec = eth_ucy.load_recording("crowds_zara01.txt", data_dir)
    p = problems.from_recording(rec, index=2, frames=(0, 300))
    few = np.flatnonzero(p.neighbour_mask.sum(1) <= 8)[:64]
    p = p.take(few)
    p = problems.Problems(**{**p.__dict__,
                             "neighbour_history": p.neighbour_history[:, :8],
                             "neighbour_present": p.neighbour_present[:, :8],
                             "neighbour_future": p.neighbour_future[:, :8],
                             "neighbour_mask": p.neighbour_mask[:, :8]})
    c = cand.generate(jax.random.PRNGKey(0), p, chunk=64, buckets=())
    return p, c


def test_candidates_and_labels(zara_slice):
    p, c = zara_slice
    assert c.h.shape == (len(p), 4, 8) and c.valid.any(-1).mean() > 0.9
    assert np.all(c.labels[~c.valid] == 0) and np.all(c.labels >= 0)
    # Nearly always one candidate is the human's own class (label 0).
    best = np.min(np.where(c.valid, c.labels, np.inf), -1)
    assert np.mean(best[c.valid.any(-1)] == 0) > 0.9


def test_short_training_lowers_the_loss(zara_slice):
    p, c = zara_slice
    config = fit.TrainConfig(learning_rate=3e-3, lr_decay=1.0, history_noise=0.0)
    net_config = network.NetworkConfig(dropout_mlp=0.0, dropout_encoder=0.0)
    params = network.init_params(jax.random.PRNGKey(1), net_config)
    opt = fit.make_optimiser(config)
    state = opt.init(params)
    step = fit.make_step(opt, config, net_config)
    before = fit.mean_loss(params, p, c, net_config)
    usable = np.flatnonzero(c.valid.any(-1))[:32]
    pd, cd = fit.as_dicts(p, c, usable)
    for i in range(40):
        params, state, _ = step(params, state, pd, cd, jax.random.PRNGKey(i))
    after = fit.mean_loss(params, p.take(usable), c.take(usable), net_config)
    assert after < 0.5 * before


# Slow (24-43 s on 2 cores, 2026-12-24; cut for CI's budget): in CI the training step is
# test_short_training_lowers_the_loss, the candidates test_candidates_and_labels, the
# evaluation's rules and subsets tests/test_table1_rules.py and tests/test_selectors.py.
@pytest.mark.slow
def test_cli_train_then_evaluate_end_to_end(data_dir, tmp_path, capsys):
    ckpt = tmp_path / "ck" / "hotel.msgpack"
    # 32 roadmap samples (the training preset's 256 in the shipped runs): the candidate compile
    # and solve dominate the test; every output checked below is the same either way
    assert main(["train", "--test-scene", "hotel", "--quick", "--set", "train.max_problems=64",
                 "--set", "candidates.n_samples=32",
                 "--data-dir", str(data_dir), "--out", str(ckpt)]) == 0
    params, config, meta = checkpoint.load(ckpt)
    assert meta["test_scene"] == "hotel" and "biwi_hotel.txt" not in meta["train_files"]
    assert meta["candidates"] == "ours" and meta["guidance"]["n_samples"] == 32
    out = tmp_path / "t1"
    assert main(["evaluate-prediction", "--scenes", "hotel", "--max-samples", "48",
                 "--set", "candidates.n_samples=32",
                 "--data-dir", str(data_dir), "--checkpoint-dir", str(ckpt.parent),
                 "--out", str(out)]) == 0
    table = json.loads((out / "table1.json").read_text())
    assert set(evaluate.scene_keys(table)) == {"hotel", "avg"}
    assert table["candidates"] == "ours" and table["weights"] == {"hotel": "ours"}
    assert set(TABLE1_KEYS) <= set(table["hotel"]) and "n_samples" in table["hotel"]
    assert table["hotel"]["n"] == table["hotel"]["n_samples"]
    assert (out / "table1.md").read_text().startswith("# Table I")
    assert "J_theta" in capsys.readouterr().out


@pytest.mark.slow  # 24 s of CI; covered by test_reference_candidates.py, test_goal_rule.py
def test_cli_train_then_evaluate_reference_candidates(data_dir, tmp_path, capsys):
    ckpt = tmp_path / "ck" / "eth.msgpack"
    assert main(["train", "--test-scene", "eth", "--quick", "--set", "train.max_problems=64",
                 "--candidates", "reference", "--set", "candidates.n_samples=32",
                 "--data-dir", str(data_dir), "--out", str(ckpt)]) == 0
    _, _, meta = checkpoint.load(ckpt)
    assert meta["candidates"] == "reference" and checkpoint.generator(meta) == "reference"
    assert meta["candidate_config"] == dataclasses.asdict(dataclasses.replace(
        cand.CandidateConfig.reference(), n_samples=32))
    assert meta["guidance"]["candidate_order"] == "longest"
    assert meta["guidance"]["n_samples"] == 32 and not meta["guidance"]["direct_candidate"]
    out = tmp_path / "t1"
    assert main(["evaluate-prediction", "--scenes", "eth", "--max-samples", "48",
                 "--candidates", "reference", "--set", "candidates.n_samples=32",
                 "--hard-subset", "5",
                 "--data-dir", str(data_dir), "--checkpoint-dir", str(ckpt.parent),
                 "--out", str(out)]) == 0
    table = json.loads((out / "table1.json").read_text())
    assert table["candidates"] == "reference" and table["weights"] == {"eth": "reference"}
    assert set(TABLE1_KEYS) <= set(table["eth"]) and table["eth"]["len_errors_subset"]["n"] <= 5
    assert table["eth"]["n_len_errors"] <= table["eth"]["n"] <= 48
    assert table["eth"]["selectors"]["not_h0"]["n"] == table["eth"]["n_not_h0"]
    assert "Candidates: reference" in capsys.readouterr().out


def test_evaluation_refuses_a_fold_that_saw_the_scene(data_dir, tmp_path, capsys):
    params = network.init_params(jax.random.PRNGKey(0))
    checkpoint.save(tmp_path / "eth.msgpack", params, network.NetworkConfig(),
                    meta={"test_scene": None})
    assert main(["evaluate-prediction", "--scenes", "eth", "--checkpoint-dir", str(tmp_path),
                 "--data-dir", str(data_dir), "--out", str(tmp_path / "o")]) == 1
    assert "not a clean leave-one-out" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
