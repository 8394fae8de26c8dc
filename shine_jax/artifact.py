"""The exported-step artifact file format, shared by shine_jax.export (writer) and
shine_jax.runtime (reader). Imports jax and numpy only: no flax, no planner code.

File: one line of compact UTF-8 JSON, the header, then a newline, then the payloads of
header["functions"] back to back (each a jax.export serialization; their sizes and SHA256 are
in the header). The header starts with ``{"format":"shine-jax-step","version":2`` and ends
with ``"header_sha256":"..."}``, the SHA256 of the line as it would read without that field
(version 1 had no header checksum: a flipped bit in a config value loaded silently). It also
holds the planner kind and config, the platforms, the jax version, and the flat leaves (name,
shape, dtype) of the inputs and outputs:

    inputs:  state [...], observation [...]     outputs: command {...}, state [...], info [...]

Leaf names are the pytree paths of the planner's PlannerState / Observation / StepInfo fields
("robot_pose", "kalman.mean"), in flattening order.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from shine_jax.errors import CheckpointError

FORMAT = "shine-jax-step"
VERSION = 2
MAGIC = b'{"format":"shine-jax-step"'  #: how every artifact file begins
_MAX_HEADER = 1 << 20  # bytes searched for the end of the header line
_HEADER_SUM = re.compile(rb',"header_sha256":"([0-9a-f]{64})"\}$')  # how the header line ends


# -- file format -----------------------------------------------------------------------------------


def pack(header: Mapping[str, Any], payloads: Sequence[tuple[str, bytes]]) -> bytes:
    """The artifact bytes: header line (format, version first; payload sizes added) + payloads.

    header: the JSON-able header fields (any format, version or functions entry is replaced);
    payloads: [(function name, serialized bytes)] in file order.
    """
    functions = [{"name": name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
                 for name, data in payloads]
    body = {k: v for k, v in header.items() if k not in ("format", "version", "functions")}
    full = {"format": FORMAT, "version": VERSION, **body, "functions": functions}
    line = json.dumps(full, separators=(",", ":"), allow_nan=False).encode()
    assert b"\n" not in line and line.startswith(MAGIC) and line.endswith(b"}")
    line = line[:-1] + b',"header_sha256":"' + hashlib.sha256(line).hexdigest().encode() + b'"}'
    return line + b"\n" + b"".join(data for _, data in payloads)


def unpack(data: bytes, where: str) -> tuple[dict, dict[str, bytes]]:
    """(header, {function name: payload}) of artifact bytes; CheckpointError on any problem.

    where: the file name (or other origin) that error messages start with.
    """
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{where}: not a {FORMAT} artifact")
    end = data.find(b"\n", 0, _MAX_HEADER)
    if end < 0:
        raise CheckpointError(f"{where}: truncated artifact (no end of header)")
    try:
        header = json.loads(data[:end].decode())
    except ValueError:
        raise CheckpointError(f"{where}: corrupt artifact header") from None
    if not isinstance(header, dict) or header.get("version") != VERSION:
        version = header.get("version") if isinstance(header, dict) else None
        raise CheckpointError(f"{where}: artifact version {version!r} is not "
                              f"supported (expected {VERSION}; re-export with `shine export`)")
    summed = _HEADER_SUM.search(data[:end])  # the field parsed is this one: the line's last
    header.pop("header_sha256", None)
    if summed is None or (hashlib.sha256(data[:summed.start()] + b"}").hexdigest()
                          != summed.group(1).decode()):
        raise CheckpointError(f"{where}: corrupt artifact header (checksum mismatch)")
    try:
        functions = [(str(f["name"]), int(f["bytes"]), str(f["sha256"]))
                     for f in header["functions"]]
        _ = [leaf_spec(s) for group in ("state", "observation") for s in header["inputs"][group]]
        _ = [leaf_spec(s) for s in [header["outputs"]["command"], *header["outputs"]["state"],
                                    *header["outputs"]["info"]]]
        platforms = [str(p) for p in header["platforms"]]
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"{where}: corrupt artifact header (missing or bad fields)") from None
    if not platforms:
        raise CheckpointError(f"{where}: corrupt artifact header (no platforms)")
    payload = memoryview(data)[end + 1:]
    expected = sum(n for _, n, _ in functions)
    if len(payload) < expected:
        raise CheckpointError(f"{where}: truncated artifact ({len(payload)} of {expected} "
                              "payload bytes)")
    if len(payload) > expected:
        raise CheckpointError(f"{where}: corrupt artifact ({len(payload) - expected} bytes of "
                              "trailing data)")
    out, offset = {}, 0
    for name, n, digest in functions:
        chunk = bytes(payload[offset:offset + n])
        offset += n
        if hashlib.sha256(chunk).hexdigest() != digest:
            raise CheckpointError(f"{where}: corrupt artifact (checksum mismatch in {name!r})")
        out[name] = chunk
    return header, out


def read(path: str | os.PathLike) -> bytes:
    """The bytes of an artifact file (CheckpointError when it does not exist)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: exported step not found (create it with `shine export`)")
    return path.read_bytes()


def read_header(path: str | os.PathLike) -> dict:
    """The validated JSON header of an artifact file (CheckpointError on a bad file)."""
    return unpack(read(path), str(path))[0]


def leaf_spec(entry: Mapping[str, Any]) -> tuple[str, tuple[int, ...], str]:
    """(name, shape, dtype name) of one header leaf entry (ValueError / TypeError when bad)."""
    name, shape, dtype = entry["name"], tuple(int(d) for d in entry["shape"]), entry["dtype"]
    if not isinstance(name, str) or not isinstance(dtype, str):
        raise ValueError("bad leaf entry")
    np.dtype(dtype)  # raises TypeError for an unknown dtype name
    return name, shape, dtype


# -- leaves and names ------------------------------------------------------------------------------


def _key_name(key: Any) -> str:
    for attr in ("name", "key", "idx"):
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return str(key)


def named_leaves(tree: Any) -> dict[str, Any]:
    """{dotted pytree path: leaf} of any pytree (e.g. a StepInfo), in flattening order."""
    pairs = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {".".join(_key_name(k) for k in path) or "value": leaf for path, leaf in pairs}


def leaf_specs(tree: Any) -> list[dict[str, Any]]:
    """Header entries [{"name", "shape", "dtype"}] of a pytree's leaves (arrays or avals)."""
    return [{"name": name, "shape": [int(d) for d in leaf.shape],
             "dtype": str(np.dtype(leaf.dtype))} for name, leaf in named_leaves(tree).items()]


def flatten_inputs(state: Any, observation: Any) -> tuple[list, list]:
    """(state leaves, observation leaves) of the planner's pytrees, in artifact header order."""
    return jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(observation)
