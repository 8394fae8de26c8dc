"""Candidate homology classes for planning problems, generated in batches with the guidance planner.

Each problem is planned with `shine_jax.guidance.plan` under the training preset (N = 12,
dt = 0.4 s), from the origin with the human's start velocity to its goal and the four goals
around it (goal cost: distance to the human's goal), around its neighbours' recorded futures
(radius 0.45 m). Problems are grouped by neighbour count into capacity buckets (neighbours are
stored nearest first, so cutting the slots is exact), and each bucket runs as fixed-size chunks of
one jitted vmap: one compilation per (bucket, chunk) shape.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import guidance
from train.problems import GOAL_OFFSETS, RADIUS, Problems, class_labels, human_h

BUCKETS = (8, 16, 32, 80)


@dataclasses.dataclass(frozen=True)
class Candidates:
    """Candidate classes of B problems: h (B, K, M), valid (B, K), length (B, K), acceleration
    (B, K) (J_len, J_acc), human_h (B, M), labels (B, K) (0 for the human's class; padded slots 0);
    paths (B, K, N+1, 2) m, the guidance paths, only when generated with keep_paths (else None).
    """

    h: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    acceleration: np.ndarray
    human_h: np.ndarray
    labels: np.ndarray
    paths: np.ndarray | None = None

    def take(self, index) -> Candidates:
        return Candidates(**{f.name: None if getattr(self, f.name) is None
                             else getattr(self, f.name)[index] for f in dataclasses.fields(self)})


def training_config(**overrides) -> guidance.GuidanceConfig:
    return dataclasses.replace(guidance.GuidanceConfig.training(), **overrides)


@functools.lru_cache(maxsize=8)
def _planner(config: guidance.GuidanceConfig):
    return jax.jit(_batched(config))


@functools.lru_cache(maxsize=8)
def _batched(config: guidance.GuidanceConfig):
    goal_costs = jnp.asarray(np.linalg.norm(GOAL_OFFSETS, axis=-1), jnp.float32)

    def one(key, start_velocity, goals, obstacles, mask):
        radii = jnp.full(obstacles.shape[0], RADIUS, jnp.float32)
        r = guidance.plan(key, jnp.zeros(2), start_velocity, goals, goal_costs, obstacles, radii,
                          config, obstacle_mask=mask)
        return r.h, r.valid, r.length, r.acceleration, r.paths

    return jax.vmap(one)


def generate(key: jax.Array, problems: Problems, config: guidance.GuidanceConfig | None = None,
             chunk: int = 256, label_kind: str = "mse", progress: bool = False,
             buckets: tuple[int, ...] = BUCKETS, device_list=None,
             keep_paths: bool = False) -> Candidates:
    """Candidates for every problem (fresh keys per problem from key).

    chunk: problems per jitted call; buckets: neighbour-slot capacities (one compilation each);
    device_list: split every chunk over these devices (shine_jax.sharding; same result).
    keep_paths: also return the guidance paths (Candidates.paths; about 100 floats per problem).
    """
    config = config or training_config()
    n, m = problems.neighbour_mask.shape
    k = config.n_paths
    out_h = np.zeros((n, k, m), np.float32)
    out_valid = np.zeros((n, k), bool)
    out_len = np.zeros((n, k), np.float32)
    out_acc = np.zeros((n, k), np.float32)
    out_paths = np.zeros((n, k, config.horizon_steps + 1, 2), np.float32) if keep_paths else None
    if device_list is not None and len(device_list) > 1:
        from shine_jax import sharding

        batched = _batched(config)
        planner = functools.partial(sharding.sharded_call, batched, device_list=device_list)
    else:
        planner = _planner(config)
    keys = jax.random.split(key, max(n, 1))
    counts = problems.neighbour_mask.sum(1)
    buckets = [b for b in buckets if b < m] + [m]
    done = np.zeros(n, bool)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, unit="problem", desc="candidates", leave=False)
    for cap in buckets:
        idx = np.flatnonzero(~done & (counts <= cap))
        done[idx] = True
        for lo in range(0, len(idx), chunk):
            part = idx[lo:lo + chunk]
            pad = np.resize(part, chunk)  # fixed chunk shape: repeat indices, drop them after
            h, valid, length, acc, paths = planner(
                keys[pad], jnp.asarray(problems.start_velocity[pad]),
                jnp.asarray(problems.goals[pad]),
                jnp.asarray(problems.neighbour_future[pad, :cap]),
                jnp.asarray(problems.neighbour_mask[pad, :cap]))
            q = len(part)
            out_h[part, :, :cap] = np.asarray(h)[:q]
            out_valid[part] = np.asarray(valid)[:q]
            out_len[part] = np.asarray(length)[:q]
            out_acc[part] = np.asarray(acc)[:q]
            if keep_paths:
                out_paths[part] = np.asarray(paths)[:q]
            if bar is not None:
                bar.update(q)
    if bar is not None:
        bar.close()
    hh = np.asarray(human_h(problems))
    labels = np.asarray(class_labels(jnp.asarray(out_h), jnp.asarray(hh),
                                     jnp.asarray(problems.neighbour_mask), label_kind))
    labels = np.where(out_valid, labels, 0.0).astype(np.float32)
    return Candidates(out_h, out_valid, out_len, out_acc, hh, labels, out_paths)
