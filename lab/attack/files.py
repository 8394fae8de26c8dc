"""Failures files (shine attack's failures.npz): save, load, read their info."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import atomic
from shine_lab.attack.config import CROWD_FIELDS, FORMAT, SCENARIO_FIELDS
from shine_sim.scenarios import Scenario
from shine_sim.social_force import CrowdState


def save_failures(path: str | os.PathLike, scenarios: Scenario, *, keys=None,
                  info: dict[str, Any] | None = None, meta: dict[str, Any] | None = None) -> Path:
    """Write a batched Scenario (N,) and its planner keys (N, 2) as an .npz that
    ``load_failures`` reads (and `shine bench --scenarios` replays); info: per-failure arrays
    (N, ...) stored under "info.NAME"; meta: JSON-able settings. Atomic (a temporary file, then
    a rename)."""
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT)}
    for name in SCENARIO_FIELDS:
        arrays[name] = np.asarray(getattr(scenarios, name))
    for name in CROWD_FIELDS:
        arrays[f"crowd.{name}"] = np.asarray(getattr(scenarios.crowd, name))
    n = arrays["robot_start"].shape[0] if arrays["robot_start"].ndim == 2 else None
    if n is None:
        raise ValueError("save_failures needs a batched Scenario (a leading axis)")
    arrays["walls"] = np.asarray(scenarios.walls, np.float64).reshape(-1, 4)
    if keys is not None:
        arrays["keys"] = np.asarray(keys, np.uint32).reshape(-1, 2)
    for name, value in (info or {}).items():
        arrays[f"info.{name}"] = np.asarray(value)
    arrays["meta"] = np.array(json.dumps(meta or {}, default=str))
    return atomic.write_with(path, lambda f: np.savez(f, **arrays), binary=True)


def _read(path) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"failures file {path}: not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"failures file {path}: not a readable .npz ({msg})") from None
    if "format" not in data or str(data["format"]) != FORMAT:
        raise ValueError(f"failures file {path}: not a {FORMAT!r} file (no 'format' entry)")
    missing = [k for k in (*SCENARIO_FIELDS, *(f"crowd.{c}" for c in CROWD_FIELDS), "walls")
               if k not in data]
    if missing:
        raise ValueError(f"failures file {path}: missing {', '.join(missing)}")
    n = data["robot_start"].shape[0] if data["robot_start"].ndim == 2 else -1
    shapes = {"robot_start": (n, 3), "goal": (n, 2), "success_x": (n,), "goal_radius": (n,),
              "use_success_x": (n,)}
    for k, shape in shapes.items():
        if data[k].shape != shape:
            raise ValueError(f"failures file {path}: {k} has shape {data[k].shape}, expected "
                             f"{shape}")
    p = data["crowd.mask"].shape[-1] if data["crowd.mask"].ndim == 2 else -1
    for k, shape in (("crowd.positions", (n, p, 2)), ("crowd.velocities", (n, p, 2)),
                     ("crowd.goals", (n, p, 2)), ("crowd.desired_speed", (n, p)),
                     ("crowd.mask", (n, p))):
        if data[k].shape != shape:
            raise ValueError(f"failures file {path}: {k} has shape {data[k].shape}, expected "
                             f"{shape}")
    if "keys" in data and data["keys"].shape != (n, 2):
        raise ValueError(f"failures file {path}: keys has shape {data['keys'].shape}, "
                         f"expected {(n, 2)}")
    for k, v in data.items():
        if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            raise ValueError(f"failures file {path}: {k} has non-finite values")
    return data


def load_failures(path: str | os.PathLike) -> Scenario:
    """The batched Scenario (N,) of a file written by ``save_failures``. A missing, unreadable
    or malformed file raises a one-line ValueError naming it."""
    data = _read(path)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    crowd = CrowdState(positions=f32(data["crowd.positions"]),
                       velocities=f32(data["crowd.velocities"]),
                       goals=f32(data["crowd.goals"]),
                       desired_speed=f32(data["crowd.desired_speed"]),
                       mask=jnp.asarray(data["crowd.mask"], bool))
    walls = tuple(tuple(float(c) for c in w) for w in data["walls"].reshape(-1, 4))
    return Scenario(robot_start=f32(data["robot_start"]), goal=f32(data["goal"]),
                    success_x=f32(data["success_x"]), goal_radius=f32(data["goal_radius"]),
                    use_success_x=jnp.asarray(data["use_success_x"], bool), crowd=crowd,
                    switch_times=f32(data["switch_times"]),
                    switch_goals=f32(data["switch_goals"]), walls=walls)


def load_failure_keys(path: str | os.PathLike) -> jax.Array | None:
    """The planner keys (N, 2) uint32 stored with the failures (None if the file has none)."""
    data = _read(path)
    return jnp.asarray(data["keys"], jnp.uint32) if "keys" in data else None


def load_failure_info(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """(per-failure info arrays {NAME: (N, ...)}, meta dict) of a failures file."""
    data = _read(path)
    info = {k[5:]: v for k, v in data.items() if k.startswith("info.")}
    return info, json.loads(str(data["meta"])) if "meta" in data else {}
