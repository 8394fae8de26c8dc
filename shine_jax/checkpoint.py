"""Network checkpoints: one msgpack file with the parameters, their config and metadata.

Layout: {"format": "shine-jax-network", "version": 2, "config": NetworkConfig fields,
"meta": free JSON-able dict (test scene, epochs, metrics), "params": the parameter tree,
"sha256": the digest of the msgpack serialisation of the other five fields}. `load` checks the
digest (a truncated or bit-flipped file fails it, or fails to parse), the format, the version,
the fields (unknown ones are rejected), the config and every parameter's shape against a freshly
initialised network, and raises CheckpointError with one line naming the file on any problem.
Version 1 files (no digest) still load. `save` writes to a temporary file and renames it, so a
checkpoint is never half-written.

Shipped weights, one set per candidate generator (shine_train.candidates.CandidateConfig) that
trained
them: "ours" in shine_jax/weights/NAME.msgpack, "reference" in shine_jax/weights/reference/. A
checkpoint records its generator as meta["candidates"] (checkpoints from before the switch have
none and were trained on "ours").
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from importlib import resources
from pathlib import Path

import jax
import numpy as np
from flax import serialization
from flax.traverse_util import flatten_dict

from shine_jax import atomic, network
from shine_jax.errors import CheckpointError, ShineError  # noqa: F401 (re-exported)

FORMAT = "shine-jax-network"
VERSION = 2
#: Versions `load` reads (1: before the digest).
READABLE_VERSIONS = (1, 2)
_FIELDS = ("config", "format", "meta", "params", "version")
SHIPPED = ("eth", "hotel", "univ", "zara1", "zara2", "all")
#: Candidate generators a checkpoint can be trained on
#: (shine_train.candidates.CandidateConfig.named).
CANDIDATE_GENERATORS = ("ours", "reference")


def digest(payload: dict) -> str:
    """sha256 of the msgpack serialisation of the payload's fields (without "sha256")."""
    body = {k: v for k, v in payload.items() if k != "sha256"}
    return hashlib.sha256(serialization.msgpack_serialize(body)).hexdigest()


def write_payload(path: str | os.PathLike, payload: dict) -> Path:
    """Add the digest to payload and write it as msgpack atomically (temporary file, rename)."""
    payload = dict(payload)
    payload["sha256"] = digest(payload)
    return atomic.write_bytes(path, serialization.msgpack_serialize(payload))


def read_payload(path: str | os.PathLike, *, format: str, versions: tuple[int, ...],
                 fields: tuple[str, ...], digest_from: int = 1, what: str = "checkpoint"
                 ) -> dict:
    """The checked msgpack payload of a checkpoint file of any kind.

    Checks, each failure a one-line CheckpointError naming the file: the file exists and
    parses, its "format" is `format`, its "version" is one of `versions`, it has no field
    outside `fields` (+ "sha256" from version `digest_from` on) and, from `digest_from` on, its
    digest matches (a truncated, bit-flipped or edited file fails here)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: {what} not found")
    try:
        payload = serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # msgpack raises several types on corrupt data
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != format:
        raise CheckpointError(f"{path}: not a {format} checkpoint")
    version = payload.get("version")
    if version not in versions:
        expected = versions[0] if len(versions) == 1 else f"one of {versions}"
        raise CheckpointError(f"{path}: checkpoint version {version} is not supported "
                              f"(expected {expected})")
    signed = version >= digest_from
    unknown = sorted(set(payload) - set(fields) - ({"sha256"} if signed else set()))
    if unknown:
        raise CheckpointError(f"{path}: unknown checkpoint field {unknown[0]!r}")
    if signed:
        try:
            intact = payload.get("sha256") == digest(payload)
        except Exception:  # a damaged tree that does not serialise again
            intact = False
        if not intact:
            raise CheckpointError(f"{path}: checksum mismatch (the file is damaged or was "
                                  f"edited)")
    return payload


def restore_params(path: str | os.PathLike, got, template):
    """The stored parameter tree `got` as float32 numpy arrays, checked against `template` (a
    parameter tree or its jax.eval_shape): every parameter present with the template's shape,
    none extra, all finite; a one-line CheckpointError naming the file otherwise. Returns the
    state-dict tree (nested dicts)."""
    expected = flatten_dict(serialization.to_state_dict(template))
    got_flat = flatten_dict(got) if isinstance(got, dict) else {}
    for name, leaf in expected.items():
        if name not in got_flat:
            raise CheckpointError(f"{path}: parameter {'/'.join(name)} is missing")
        if np.shape(got_flat[name]) != np.shape(leaf):
            raise CheckpointError(f"{path}: parameter {'/'.join(name)} has shape "
                                  f"{np.shape(got_flat[name])}, expected {np.shape(leaf)}")
    extra = sorted(set(got_flat) - set(expected))
    if extra:
        raise CheckpointError(f"{path}: unexpected parameter {'/'.join(extra[0])}")
    params = jax.tree.map(lambda x: np.asarray(x, np.float32), got)
    if not all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params)):
        raise CheckpointError(f"{path}: parameters contain NaN or inf")
    return params


def save(path: str | os.PathLike, params, config: network.NetworkConfig, *,
         meta: dict | None = None) -> Path:
    """Write params (the network's parameter tree), its config and meta to path atomically."""
    return write_payload(path, {
        "config": json.dumps(dataclasses.asdict(config)),
        "format": FORMAT,
        "meta": json.dumps(meta or {}),
        "params": serialization.to_state_dict(jax.tree.map(np.asarray, params)),
        "version": VERSION,
    })


def _config_from(text: str, where: str) -> network.NetworkConfig:
    try:
        fields = json.loads(text)
        if "mlp" in fields:
            fields["mlp"] = tuple(fields["mlp"])
        return network.NetworkConfig(**fields)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: bad network config ({e})") from None


def load(path: str | os.PathLike):
    """(params, config, meta) from a checkpoint file; CheckpointError on any problem."""
    payload = read_payload(path, format=FORMAT, versions=READABLE_VERSIONS, fields=_FIELDS,
                           digest_from=2)
    config = _config_from(payload.get("config", ""), str(path))
    try:
        meta = json.loads(payload.get("meta", "{}"))
    except ValueError:
        raise CheckpointError(f"{path}: bad metadata") from None
    template = jax.eval_shape(lambda: network.init_params(jax.random.PRNGKey(0), config))
    params = restore_params(path, payload.get("params"), template)
    return params, config, meta


def generator(meta: dict) -> str:
    """The candidate generator that trained a checkpoint, from its meta ("ours" when unrecorded)."""
    return str(meta.get("candidates") or "ours")


def _weights_root() -> Path:
    return Path(str(resources.files("shine_jax") / "weights"))


def _check_names(name: str, candidates: str) -> None:
    if name not in SHIPPED:
        raise CheckpointError(f"no shipped checkpoint {name!r} (expected one of "
                              f"{', '.join(SHIPPED)})")
    if candidates not in CANDIDATE_GENERATORS:
        raise CheckpointError(f"unknown candidate generator {candidates!r} (expected one of "
                              f"{', '.join(CANDIDATE_GENERATORS)})")


def shipped_path(name: str, candidates: str = "ours") -> Path:
    """Path of a checkpoint shipped in the package: a test scene of Table I, or 'all'; trained
    on the candidates of generator `candidates` (the file may not exist for "reference")."""
    _check_names(name, candidates)
    root = _weights_root()
    return (root if candidates == "ours" else root / candidates) / f"{name}.msgpack"


def load_shipped(name: str, candidates: str = "ours"):
    """(params, config, meta) of a shipped checkpoint; CheckpointError (one line) when the
    generator's file does not exist yet or was trained on other candidates."""
    if candidates == "ours":
        return load(shipped_path(name))
    path = shipped_path(name, candidates)
    if not path.is_file():
        how = "--all" if name == "all" else f"--test-scene {name}"
        raise CheckpointError(f"no shipped {candidates}-candidate weights for {name}; train them "
                              f"with shine train --candidates {candidates} {how} --out {path}")
    params, config, meta = load(path)
    if generator(meta) != candidates:
        raise CheckpointError(f"{path}: trained on {generator(meta)!r} candidates, expected "
                              f"{candidates!r}")
    return params, config, meta
