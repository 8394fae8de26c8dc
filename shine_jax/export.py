"""Export the planner step as one artifact file (shine_jax.artifact) for shine_jax.runtime.

    planner = build_planner("shine")                       # shipped weights ("all")
    state, obs = planner.init(blank_observation()), blank_observation()
    write_artifact("out/shine.step", planner,              # platforms: cpu (+ cuda if a GPU)
                   example_state=state, example_observation=obs)
    step = shine_jax.runtime.load("out/shine.step")        # jax only

The exported functions are `step(state_leaves, observation_leaves) -> (command, state_leaves,
info_leaves)` and `init(observation_leaves, key) -> state_leaves`, with every leaf a plain array:
the planner's flax dataclasses are flattened at the boundary (the treedefs stay here), so the
artifact needs no flax to load. Shapes are fixed at export: the number of pedestrian slots P,
the horizon and the number of guidance classes. The network weights are constants inside it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import warnings
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import export as jax_export

from shine_jax import artifact, atomic, checkpoint, kinds, network
from shine_jax.errors import UserError
from shine_jax.planner import KINDS, Observation, Planner, PlannerConfig, PlannerState

PLATFORMS = ("cpu", "cuda", "rocm", "tpu")  #: platform names jax.export lowers for
_NESTED = ("guidance", "mpc", "network", "kalman")  # PlannerConfig fields that are configs


def _config(kind: str, prediction: str, overrides: Mapping[str, Any]) -> PlannerConfig:
    """PlannerConfig(kind, prediction, **overrides); nested configs may be given as dicts."""
    if kind not in KINDS:
        raise UserError(f"unknown planner kind {kind!r}; expected one of {', '.join(KINDS)}")
    base = PlannerConfig(kind=kind)
    fields = {f.name for f in dataclasses.fields(PlannerConfig)}
    values: dict[str, Any] = {"kind": kind, "prediction": prediction}
    for name, value in overrides.items():
        if name not in fields or name == "kind":
            raise UserError(f"unknown planner config field {name!r}")
        if name in _NESTED and isinstance(value, Mapping):
            try:
                value = dataclasses.replace(getattr(base, name), **value)
            except TypeError as e:
                raise UserError(f"bad {name} config override ({e})") from None
        values[name] = value
    try:
        return PlannerConfig(**values)
    except (TypeError, ValueError) as e:
        raise UserError(f"bad planner config ({e})") from None


def build_planner(kind: str = "shine", params: Any = None, prediction: str = "kalman",
                  **config_overrides) -> Planner:
    """A Planner of the given kind with the robot's defaults (Kalman prediction of noisy tracks).

    params (shine only; ignored by lmpcc and gmpcc): None for the shipped deployment weights
    (checkpoint "all"; CheckpointError saying how to train them when missing), "random" for
    network.init_params(PRNGKey(0)) (tests and demos: the planner runs but the ranking of
    classes is meaningless), a checkpoint path (str or Path), or a parameter pytree.
    config_overrides: PlannerConfig fields; guidance, mpc, network and kalman accept a dict of
    their fields, e.g. build_planner("gmpcc", guidance={"n_samples": 16}); the shared quantities
    are PlannerConfig's own (build_planner("gmpcc", horizon_steps=20); a section value alone is
    adopted by PlannerConfig and reaches every stage).
    """
    config = _config(kind, prediction, config_overrides)
    if kind not in kinds.LEARNED:
        return Planner(config, None)
    if isinstance(params, str) and params == "random":
        params = network.init_params(jax.random.PRNGKey(0), config.network)
    elif params is None or isinstance(params, str | os.PathLike):
        path = checkpoint.shipped_path("all") if params is None else Path(params)
        if params is None and not path.is_file():
            raise checkpoint.CheckpointError(
                f"shipped SHINE weights {path} not found: train them with `shine train --all "
                f"--out {path}` (or use random weights: --random-weights / params='random')")
        params, net_config, _ = checkpoint.load(path)
        if "network" not in config_overrides:
            config = dataclasses.replace(config, network=net_config)
        elif net_config != config.network:
            raise checkpoint.CheckpointError(f"{path}: network config differs from the override")
    return Planner(config, params)


def default_planner(fallback_random: bool = True) -> Planner:
    """The planner of the default export (build_planner()), cached.

    With fallback_random, random weights (with a warning) while the shipped ones are missing.
    """
    key = bool(fallback_random)
    if key not in _DEFAULT:
        try:
            _DEFAULT[key] = build_planner()
        except checkpoint.CheckpointError as e:
            if not fallback_random or checkpoint.shipped_path("all").is_file():
                raise
            warnings.warn(f"{e}; using random weights", stacklevel=2)
            _DEFAULT[key] = build_planner(params="random")
    return _DEFAULT[key]


_DEFAULT: dict[bool, Planner] = {}


def blank_observation(n_pedestrians: int = 12, dtype=jnp.float32) -> Observation:
    """An all-zero Observation with n_pedestrians slots (none tracked; 0 for a robot without
    pedestrian tracking): shapes for export."""
    p = int(n_pedestrians)
    if p < 0:
        raise UserError(f"need a non-negative number of pedestrian slots, got {n_pedestrians}")
    z = lambda *shape: jnp.zeros(shape, dtype)
    return Observation(robot_pose=z(3), robot_velocity=z(2), goal=z(2),
                       pedestrian_positions=z(p, 2), pedestrian_velocities=z(p, 2),
                       pedestrian_mask=jnp.zeros((p,), bool),
                       pedestrian_new_track=jnp.zeros((p,), bool))


def default_platforms() -> tuple[str, ...]:
    """("cpu",), plus "cuda" when jax sees a GPU."""
    gpu = any(d.platform == "gpu" for d in jax.devices())
    return ("cpu", "cuda") if gpu else ("cpu",)


def _check_platforms(platforms: Sequence[str]) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(str(p).strip().lower() for p in platforms if str(p).strip()))
    bad = [p for p in names if p not in PLATFORMS]
    if bad or not names:
        raise UserError(f"unknown platform(s) {', '.join(bad) or '(none)'}; choose from "
                        f"{', '.join(PLATFORMS)}")
    return names


def _specs(tree: Any) -> list[jax.ShapeDtypeStruct]:
    return [jax.ShapeDtypeStruct(np.shape(x), x.dtype) for x in jax.tree_util.tree_leaves(tree)]


@dataclasses.dataclass
class _Exported:
    """The serialized functions and the header's leaf descriptions."""

    step: bytes
    init: bytes
    inputs: dict
    outputs: dict
    calling_convention: int


def _export(planner: Planner, example_state: PlannerState, example_observation: Observation,
            platforms: Sequence[str]) -> _Exported:
    platforms = _check_platforms(platforms)
    state_def = jax.tree_util.tree_structure(example_state)
    obs_def = jax.tree_util.tree_structure(example_observation)
    if obs_def != jax.tree_util.tree_structure(blank_observation(1)):
        raise UserError("example_observation must be a shine_jax.planner.Observation")
    names: dict[str, Any] = {}

    def flat_step(state_leaves, obs_leaves):
        command, state, info = planner.step(jax.tree_util.tree_unflatten(state_def, state_leaves),
                                            jax.tree_util.tree_unflatten(obs_def, obs_leaves))
        if jax.tree_util.tree_structure(state) != state_def:
            raise UserError("the planner step changed the state's structure")
        names["info"] = artifact.leaf_specs(info)
        names["state"] = artifact.leaf_specs(state)
        names["command"] = artifact.leaf_specs({"command": command})[0]
        return command, jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(info)

    def flat_init(obs_leaves, key):
        return jax.tree_util.tree_leaves(
            planner.init(jax.tree_util.tree_unflatten(obs_def, obs_leaves), key=key))

    state_specs, obs_specs = _specs(example_state), _specs(example_observation)
    step = jax_export.export(jax.jit(flat_step), platforms=platforms)(state_specs, obs_specs)
    init = jax_export.export(jax.jit(flat_init), platforms=platforms)(
        obs_specs, jax.ShapeDtypeStruct(np.shape(example_state.key), example_state.key.dtype))
    inputs = {"state": artifact.leaf_specs(example_state),
              "observation": artifact.leaf_specs(example_observation)}
    if names["state"] != inputs["state"]:
        bad = next(a for a, b in zip(names["state"], inputs["state"], strict=True) if a != b)
        raise UserError(f"the planner step returns state leaf {bad['name']!r} as {bad['shape']} "
                        f"{bad['dtype']}, unlike the example state")
    init_specs = [artifact.leaf_specs(x)[0] for x in init.out_avals]
    if [(s["shape"], s["dtype"]) for s in init_specs] != [
            (s["shape"], s["dtype"]) for s in inputs["state"]]:
        raise UserError("planner.init gives a state unlike the example state")
    outputs = {"command": names["command"], "state": names["state"], "info": names["info"]}
    return _Exported(step.serialize(), init.serialize(), inputs, outputs,
                     int(step.calling_convention_version))


def export_step(planner: Planner, example_state: PlannerState,
                example_observation: Observation, *, platforms: Sequence[str] = ("cpu",)) -> bytes:
    """jax.export serialization of the flat step (see the module docstring) for platforms.

    Only the shapes and dtypes of the examples matter (P pedestrian slots are fixed here).
    """
    return _export(planner, example_state, example_observation, platforms).step


def weights_fingerprint(params: Any) -> str | None:
    """SHA256 of the parameter leaves (float32 bytes in tree order); None without parameters."""
    if params is None:
        return None
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(params):
        digest.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
    return digest.hexdigest()


def header(planner: Planner, exported: _Exported, platforms: Sequence[str], *,
           meta: Mapping[str, Any] | None = None) -> dict:
    """The artifact header (without format, version and payload sizes: artifact.pack adds them)."""
    cfg = planner.config
    return {
        "planner": {"kind": cfg.kind, "prediction": cfg.prediction,
                    "pedestrian_slots": next(int(s["shape"][0]) for s in exported.inputs[
                        "observation"] if s["name"] == "pedestrian_mask"),
                    "weights_sha256": weights_fingerprint(planner.params),
                    "n_params": (None if planner.params is None
                                 else network.count_params(planner.params))},
        "config": dataclasses.asdict(cfg),
        "platforms": list(platforms),
        "jax_version": jax.__version__,
        "calling_convention": exported.calling_convention,
        "meta": dict(meta or {}),
        "inputs": exported.inputs,
        "outputs": exported.outputs,
    }


def write_artifact(path: str | os.PathLike, planner: Planner, *, example_state: PlannerState,
                   example_observation: Observation, platforms: Sequence[str] | None = None,
                   meta: Mapping[str, Any] | None = None) -> Path:
    """Export the step and init for platforms (default: default_platforms()) into one file.

    The file (format in shine_jax.artifact) is written to a temporary file beside path and
    renamed, so it is never half-written. meta: free JSON-able notes (e.g. the weights' origin).
    """
    platforms = _check_platforms(default_platforms() if platforms is None else platforms)
    exported = _export(planner, example_state, example_observation, platforms)
    data = artifact.pack(header(planner, exported, platforms, meta=meta),
                         [("step", exported.step), ("init", exported.init)])
    return atomic.write_bytes(path, data)


# -- the example scene and the in-process reference step (tests, demos, latency checks) ----------

_JITTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def jitted_step(planner: Planner):
    """jax.jit(planner.step), cached per planner (one compilation per planner object)."""
    if planner not in _JITTED:
        _JITTED[planner] = jax.jit(planner.step)
    return _JITTED[planner]


def example_observation(t: float, *, seed: int = 0, n_pedestrians: int = 12,
                        robot_speed: float = 1.0) -> Observation:
    """The example scene at time t (s, <= 0; the present is t = 0), as a planner Observation.

    Open loop, constant velocity: the robot drives along +x at robot_speed m/s and is at the
    origin at t = 0, goal (10, 0) m; n_pedestrians walkers at 0.8 - 1.4 m/s in random
    directions (seeded), at t = 0 in x 1.5 - 9 m, y -4 - 4 m (all tracked).
    """
    rng = np.random.default_rng(seed)
    p = n_pedestrians
    final = np.stack([rng.uniform(1.5, 9.0, p), rng.uniform(-4.0, 4.0, p)], -1)
    angle = rng.uniform(-np.pi, np.pi, p)
    speed = rng.uniform(0.8, 1.4, p)
    vel = np.stack([np.cos(angle), np.sin(angle)], -1) * speed[:, None]
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
    return Observation(
        robot_pose=f32([robot_speed * t, 0.0, 0.0]), robot_velocity=f32([robot_speed, 0.0]),
        goal=f32([10.0, 0.0]), pedestrian_positions=f32(final + vel * t),
        pedestrian_velocities=f32(vel), pedestrian_mask=jnp.ones((p,), bool),
        pedestrian_new_track=jnp.zeros((p,), bool))


def example_inputs(*, seed: int = 0, planner: Planner | None = None, n_pedestrians: int = 12,
                   step: Any = None) -> tuple[PlannerState, Observation]:
    """(planner_state, observation) pytrees of a realistic scene with full history buffers.

    The planner (default: default_planner(), the default export's planner) steps once per
    control period over the example_observation scene for buffer_length + 3 periods (2.9 s at
    the defaults) before t = 0; its commands are not applied (the scene is open loop). Returns
    the state after those steps and the observation at t = 0. step: the step function to use
    (default jitted_step(planner)).
    """
    planner = default_planner() if planner is None else planner
    step = jitted_step(planner) if step is None else step
    dt = planner.config.mpc.control_period
    n = planner.config.buffer_length + 3
    scene = lambda t: example_observation(t, seed=seed, n_pedestrians=n_pedestrians)
    state = planner.init(scene(-n * dt), key=jax.random.PRNGKey(seed))
    for k in range(n):
        state = step(state, scene((k - n) * dt))[1]
    return state, scene(0.0)


def reference_step(planner_state: PlannerState, observation: Observation,
                   planner: Planner | None = None):
    """The in-process jitted planner step: (command, next state, StepInfo) pytrees.

    planner: default default_planner(), the planner of the default export (kind shine, Kalman
    prediction, shipped weights; random weights with a warning while the shipped ones are
    missing).
    """
    return jitted_step(default_planner() if planner is None else planner)(planner_state,
                                                                           observation)
