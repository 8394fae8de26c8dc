"""Run an exported planner step (``shine export``) with jax alone: no flax, no planner code.

    step = runtime.load("out/shine.step")        # CheckpointError on a bad file
    state = step.init(observation)               # a fresh planner state (flat list)
    command, state, info = step(state, observation)

The artifact file (written by shine_jax.export.write_artifact; format in shine_jax.artifact) holds
the header and the jax.export serializations of the flat step and init. The exported functions
take and return flat lists of arrays, so no dataclass is needed to call them. The loaded
`step(state, observation)` accepts, for each argument, a list/tuple of arrays in header order, a
dict {leaf name: array}, or the planner's pytree itself; it checks every shape and dtype
(UserError naming the leaf) and returns (command (2,) [v (m/s), omega (rad/s)], next state in
the form given, info {leaf name: array}).

Non-finite observations are handled inside the exported step (the planner's own masking): NaN
pedestrians are dropped, a NaN robot state or goal gives the brake command with
info["invalid_input"] set.

Re-exported from shine_jax.artifact: FORMAT, VERSION, MAGIC, read_header, named_leaves,
leaf_specs, flatten_inputs. The example scene and the in-process reference step (they need the
planner) are in shine_jax.export.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

from shine_jax import artifact
from shine_jax.artifact import (  # noqa: F401  (re-exported)
    FORMAT,
    MAGIC,
    VERSION,
    flatten_inputs,
    leaf_specs,
    named_leaves,
    read_header,
)
from shine_jax.errors import CheckpointError, ShineError, UserError  # noqa: F401

# -- the loaded step -------------------------------------------------------------------------------


def _platforms_of(device: Any) -> set[str]:
    """jax.export platform names that can run on a device (gpu devices are cuda or rocm)."""
    return {"gpu": {"cuda", "rocm"}}.get(device.platform, {device.platform})


def _resolve_device(device: Any) -> Any:
    if device is None:
        return jax.devices()[0]
    if isinstance(device, str):
        try:
            return jax.devices(device)[0]
        except RuntimeError:
            raise UserError(f"no {device!r} device is visible to jax "
                            f"(have: {', '.join(sorted({d.platform for d in jax.devices()}))})"
                            ) from None
    return device


class LoadedStep:
    """An exported planner step; call it as step(planner_state, observation).

    header: the artifact header; state_names, observation_names, info_names: leaf names in
    order; device: where it runs.
    """

    def __init__(self, header: dict, *, step_fn, init_fn, device, where: str):
        self.header = header
        self.device = device
        self._devices = {device}
        self._where = where
        self._state = [artifact.leaf_spec(s) for s in header["inputs"]["state"]]
        self._obs = [artifact.leaf_spec(s) for s in header["inputs"]["observation"]]
        self._info = [artifact.leaf_spec(s) for s in header["outputs"]["info"]]
        self.state_names = [s[0] for s in self._state]
        self.observation_names = [s[0] for s in self._obs]
        self.info_names = [s[0] for s in self._info]
        self._dtypes = {s[2]: np.dtype(s[2]) for s in self._state + self._obs}
        self._step = jax.jit(step_fn.call)
        #: planner-state leaves known to be right: the last call's checked inputs and its
        #: outputs. Passed again unchanged (the robot's loop feeds the outputs back), they skip
        #: the per-leaf checks and placement (about 25 us of a 2 ms step on one CPU thread);
        #: observations, new every step, are always checked.
        self._trusted_state: tuple = ((), ())
        self._init = None if init_fn is None else jax.jit(init_fn.call)

    def __repr__(self) -> str:
        planner = self.header.get("planner", {})
        return (f"LoadedStep({self._where}, kind={planner.get('kind')!r}, "
                f"platforms={self.header['platforms']}, device={self.device})")

    def _leaves(self, value: Any, specs, group: str) -> tuple[list, Any]:
        """Checked leaves in header order, and how to rebuild the caller's form."""
        names = [s[0] for s in specs]
        if isinstance(value, Mapping):
            missing = [n for n in names if n not in value]
            extra = sorted(set(value) - set(names))
            if missing or extra:
                what = f"missing leaf {missing[0]!r}" if missing else f"unknown leaf {extra[0]!r}"
                raise UserError(f"{group}: {what} (expected {', '.join(names)})")
            leaves, form = [value[n] for n in names], ("dict", None)
        elif isinstance(value, list | tuple):
            leaves, form = list(value), (type(value), None)
        else:
            leaves, treedef = jax.tree_util.tree_flatten(value)
            form = ("tree", treedef)
        if specs is self._state and any(
                len(leaves) == len(known) and all(a is b for a, b in zip(leaves, known,
                                                                           strict=True))
                for known in self._trusted_state):
            return leaves, form
        if len(leaves) != len(specs):
            raise UserError(f"{group}: expected {len(specs)} leaves ({', '.join(names)}), "
                            f"got {len(leaves)}")
        out = []
        for leaf, (name, shape, dtype) in zip(leaves, specs, strict=True):
            if not (hasattr(leaf, "shape") and hasattr(leaf, "dtype")):
                leaf = np.asarray(leaf)
            if tuple(leaf.shape) != shape or leaf.dtype != self._dtypes[dtype]:
                raise UserError(f"{group} leaf {name!r}: expected shape {shape} {dtype}, got "
                                f"shape {tuple(leaf.shape)} {np.dtype(leaf.dtype)}")
            out.append(leaf)
        return self._place(out), form

    def _place(self, leaves: list) -> list:
        """Every leaf committed to self.device: a mix of committed and uncommitted (numpy)
        inputs would change jit's cache key and compile the step again (seconds) mid-run."""
        todo = [i for i, x in enumerate(leaves) if not (
            isinstance(x, jax.Array) and x.committed and x.sharding.device_set == self._devices)]
        if todo:
            for i, x in zip(todo, jax.device_put([leaves[i] for i in todo], self.device),
                            strict=True):
                leaves[i] = x
        return leaves

    @staticmethod
    def _rebuild(leaves: list, names: list[str], form) -> Any:
        kind, treedef = form
        if kind == "dict":
            return dict(zip(names, leaves, strict=True))
        if kind == "tree":
            return jax.tree_util.tree_unflatten(treedef, leaves)
        return kind(leaves)

    def __call__(self, planner_state: Any, observation: Any) -> tuple[jax.Array, Any, dict]:
        """One control step: (command (2,), next planner state (form as given), info dict)."""
        state, form = self._leaves(planner_state, self._state, "planner_state")
        obs, _ = self._leaves(observation, self._obs, "observation")
        command, new_state, info = self._step(state, obs)
        new_state = list(new_state)
        self._trusted_state = (tuple(state), tuple(new_state))
        return (command, self._rebuild(new_state, self.state_names, form),
                dict(zip(self.info_names, info, strict=True)))

    def init(self, observation: Any, seed: int = 0, form: str = "list") -> Any:
        """A fresh planner state (form "list" or "dict") for a robot that starts observing now."""
        if self._init is None:
            raise CheckpointError(f"{self._where}: the artifact has no init function")
        if form not in ("list", "dict"):
            raise UserError(f"unknown state form {form!r}; use list or dict")
        obs, _ = self._leaves(observation, self._obs, "observation")
        key = jax.device_put(jax.random.PRNGKey(seed), self.device)
        leaves = list(self._init(obs, key))
        return dict(zip(self.state_names, leaves, strict=True)) if form == "dict" else leaves


def load(path: str | os.PathLike, device: Any = None) -> LoadedStep:
    """The exported step of an artifact file, ready to call (compiled on the first call).

    device: a jax device, a platform name ("cpu", "gpu") or None (jax's default); the artifact
    must have been exported for its platform. CheckpointError on a missing, foreign, truncated,
    corrupt or wrong-version file.
    """
    from jax import export as jax_export

    where = str(path)
    header, payloads = artifact.unpack(artifact.read(path), where)
    if "step" not in payloads:
        raise CheckpointError(f"{where}: corrupt artifact (no step function)")
    functions = {}
    for name, data in payloads.items():
        try:
            functions[name] = jax_export.deserialize(bytearray(data))
        except Exception as e:  # flatbuffers raises several types on bad data
            raise CheckpointError(f"{where}: corrupt artifact ({name!r} does not deserialize: "
                                  f"{type(e).__name__})") from None
    dev = _resolve_device(device)
    if not _platforms_of(dev) & set(header["platforms"]):
        raise CheckpointError(f"{where}: exported for {','.join(header['platforms'])}, cannot "
                              f"run on {dev.platform} (re-export with --platforms)")
    step = functions["step"]
    n_state = len(header["inputs"]["state"])
    n_obs = len(header["inputs"]["observation"])
    if [len(step.in_avals), len(step.out_avals)] != [
            n_state + n_obs, 1 + n_state + len(header["outputs"]["info"])]:
        raise CheckpointError(f"{where}: corrupt artifact (header and step function disagree)")
    return LoadedStep(header, step_fn=step, init_fn=functions.get("init"), device=dev,
                      where=where)
