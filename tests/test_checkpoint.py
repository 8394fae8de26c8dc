"""Checkpoints: round trip, validation on load, atomic writes, shipped weights."""

import dataclasses

import jax
import numpy as np
import pytest
from flax import serialization

from shine_jax import checkpoint, network
from shine_jax.checkpoint import CheckpointError


@pytest.fixture(scope="module")
def params():
    return network.init_params(jax.random.PRNGKey(3))


def test_round_trip(params, tmp_path):
    path = checkpoint.save(tmp_path / "a" / "eth.msgpack", params, network.NetworkConfig(),
                           meta={"test_scene": "eth", "epochs": 2})
    loaded, config, meta = checkpoint.load(path)
    assert config == network.NetworkConfig() and meta == {"test_scene": "eth", "epochs": 2}
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(loaded), strict=True):
        np.testing.assert_array_equal(np.asarray(a), b)
    assert [p.name for p in path.parent.iterdir()] == ["eth.msgpack"]  # no temporary left


def test_corrupt_missing_and_foreign_files(params, tmp_path):
    path = checkpoint.save(tmp_path / "c.msgpack", params, network.NetworkConfig())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        checkpoint.load(path)
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        checkpoint.load(tmp_path / "nope.msgpack")
    other = tmp_path / "o.msgpack"
    other.write_bytes(serialization.msgpack_serialize({"weights": np.zeros(3)}))
    with pytest.raises(CheckpointError, match="not a shine-jax-network checkpoint"):
        checkpoint.load(other)


def test_wrong_shapes_and_config(params, tmp_path):
    small = dataclasses.replace(network.NetworkConfig(), mlp=(64, 32))
    path = checkpoint.save(tmp_path / "s.msgpack", params, small)  # params do not fit the config
    with pytest.raises(CheckpointError, match=r"parameter \S+ has shape \(\d+, \d+\), "
                       r"expected \(\d+, \d+\)"):
        checkpoint.load(path)
    bad = jax.tree.map(lambda x: x, params)
    bad = {**bad, "cost": {**bad["cost"], "bias": np.zeros(2, np.float32)}}
    path = checkpoint.save(tmp_path / "b.msgpack", bad, network.NetworkConfig())
    with pytest.raises(CheckpointError, match="parameter cost/bias has shape"):
        checkpoint.load(path)


def test_nan_parameters_are_rejected(params, tmp_path):
    bad = {**params, "cost": {**params["cost"], "bias": np.full(1, np.nan, np.float32)}}
    path = checkpoint.save(tmp_path / "n.msgpack", bad, network.NetworkConfig())
    with pytest.raises(CheckpointError, match="NaN"):
        checkpoint.load(path)


def test_unknown_shipped_name():
    with pytest.raises(CheckpointError, match="no shipped checkpoint"):
        checkpoint.shipped_path("atlantis")


@pytest.mark.parametrize("candidates", ["ours", "reference"])
@pytest.mark.parametrize("name", checkpoint.SHIPPED)
def test_shipped_weights_load_and_are_clean_folds(name, candidates):
    """The package ships the five leave-one-out folds and the all-scene model, for our
    candidate generator and for the reference's (issue 23: that row end to end)."""
    params, config, meta = checkpoint.load_shipped(name, candidates=candidates)
    assert config == network.NetworkConfig()
    assert checkpoint.generator(meta) == candidates
    scene = None if name == "all" else name
    assert meta["test_scene"] == scene
    if scene is not None:
        from shine_train.eth_ucy import SCENES

        assert not set(SCENES[scene]) & set(meta["train_files"])


def test_shipped_reference_weights_path_and_missing_file_error(monkeypatch, tmp_path):
    assert checkpoint.shipped_path("zara1", "reference").parts[-3:] == (
        "weights", "reference", "zara1.msgpack")
    assert checkpoint.shipped_path("zara1") == checkpoint.shipped_path("zara1", "ours")
    monkeypatch.setattr(checkpoint, "_weights_root", lambda: tmp_path)
    with pytest.raises(CheckpointError) as e:
        checkpoint.load_shipped("zara1", candidates="reference")
    message = str(e.value)
    assert "\n" not in message
    assert message.startswith("no shipped reference-candidate weights for zara1; train them "
                              "with shine train --candidates reference --test-scene zara1")
    with pytest.raises(CheckpointError, match="unknown candidate generator 'mine'"):
        checkpoint.load_shipped("zara1", candidates="mine")


def test_shipped_reference_weights_load_and_record_their_generator(params, monkeypatch,
                                                                   tmp_path):
    monkeypatch.setattr(checkpoint, "_weights_root", lambda: tmp_path)
    checkpoint.save(tmp_path / "reference" / "eth.msgpack", params, network.NetworkConfig(),
                    meta={"test_scene": "eth", "candidates": "reference"})
    _, _, meta = checkpoint.load_shipped("eth", candidates="reference")
    assert checkpoint.generator(meta) == "reference"
    assert checkpoint.generator({"test_scene": "eth"}) == "ours"  # older checkpoints
    checkpoint.save(tmp_path / "reference" / "hotel.msgpack", params, network.NetworkConfig(),
                    meta={"test_scene": "hotel"})
    with pytest.raises(CheckpointError, match="trained on 'ours' candidates, expected "
                       "'reference'"):
        checkpoint.load_shipped("hotel", candidates="reference")
