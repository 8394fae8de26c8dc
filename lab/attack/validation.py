"""Validation in the full closed loop: failures, their passing patterns, the Replayer."""

from __future__ import annotations

import time

import jax
import numpy as np

from shine_lab.attack.box import take
from shine_sim import env as env_lib
from shine_sim.scenarios import Scenario


def classify(ped_velocity, robot_heading, rel_position, standing_speed: float = 0.2
             ) -> tuple[np.ndarray, np.ndarray]:
    """(pattern index into PATTERNS, side index into SIDES) of colliding pedestrians.

    ped_velocity (..., 2) world frame (m/s, e.g. over the last second); robot_heading (...)
    rad; rel_position (..., 2) pedestrian minus robot, world frame (m)."""
    vel = np.asarray(ped_velocity, np.float64)
    psi = np.asarray(robot_heading, np.float64)
    rel = np.asarray(rel_position, np.float64)
    c, s = np.cos(psi), np.sin(psi)
    to_robot = lambda v: np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]],
                                  -1)
    v_r, p_r = to_robot(vel), to_robot(rel)
    speed = np.sqrt(np.sum(v_r * v_r, -1))
    phi = np.degrees(np.arctan2(v_r[..., 1], v_r[..., 0]))
    pattern = np.where(
        speed < standing_speed, 5,
        np.where(np.abs(phi) >= 135.0, 0,
                 np.where(np.abs(phi) <= 45.0, np.where(p_r[..., 0] >= 0.0, 3, 4),
                          np.where(phi > 0.0, 2, 1))))
    side = np.where(p_r[..., 1] >= 0.0, 0, 1)
    return pattern.astype(np.int32), side.astype(np.int32)


def failures_empty() -> dict[str, np.ndarray]:
    """``failures``' dict with no episodes."""
    z = np.zeros((0,), np.int32)
    return {"failure": np.zeros((0,), bool), "collided": np.zeros((0,), bool),
            "speed": np.zeros((0,), np.float32), "pedestrian": z, "pattern": z, "side": z,
            "end_step": z}


def failures(traj, *, moving_speed: float = 0.1, standing_speed: float = 0.2,
             dt: float = 0.05, window: float = 1.0) -> dict[str, np.ndarray]:
    """Per episode of a batched numpy Trajectory: failure (collided with the robot faster than
    moving_speed at the collision row), speed there, the colliding pedestrian, its pattern and
    side (``classify`` on its velocity over the last `window` s), end_step."""
    end = np.asarray(traj.end_step)
    n = end.shape[0]
    rows = np.arange(n)
    pose = np.asarray(traj.robot_pose)
    peds = np.asarray(traj.pedestrian_positions)
    mask = np.asarray(traj.pedestrian_mask, bool)
    speed = np.abs(np.asarray(traj.robot_velocity)[rows, end, 0])
    collided = np.asarray(traj.collided, bool)
    at = pose[rows, end]
    d = np.sqrt(np.sum((peds[rows, end] - at[:, None, :2]) ** 2, -1))
    who = np.argmin(np.where(mask, d, np.inf), -1)
    back = np.maximum(end - int(round(window / dt)), 0)
    span = np.maximum(end - back, 1) * dt
    vel = (peds[rows, end, who] - peds[rows, back, who]) / span[:, None]
    rel = peds[rows, end, who] - at[:, :2]
    pattern, side = classify(vel, at[:, 2], rel, standing_speed)
    return {"failure": collided & (speed > moving_speed), "collided": collided,
            "speed": speed, "pedestrian": who.astype(np.int32), "pattern": pattern,
            "side": side, "end_step": end.astype(np.int32)}


class Replayer:
    """The full closed loop: ``env.run_batch`` compiled once for chunks of `chunk` episodes
    (the last one padded); call(scenarios, keys) -> numpy Trajectory (n,). seconds, episodes:
    replay time after compilation and the episodes it covered (padding included)."""

    def __init__(self, planner, env_config: env_lib.EnvConfig, chunk: int):
        self.planner, self.env_config, self.chunk = planner, env_config, chunk
        self._compiled = None
        self.seconds = 0.0  # replay time after compilation
        self.episodes = 0  # episodes replayed (padding included)
        self.compile_seconds = 0.0

    def prepare(self, scenarios: Scenario, keys: jax.Array) -> None:
        """Compile for chunks shaped like (scenarios, keys)'s first episodes (once)."""
        if self._compiled is None:
            idx = np.resize(np.arange(keys.shape[0]), self.chunk)
            t0 = time.time()
            self._compiled = env_lib.compile_batch(self.planner, take(scenarios, idx),
                                                   self.env_config, keys[idx])
            self.compile_seconds = time.time() - t0

    def __call__(self, scenarios: Scenario, keys: jax.Array):
        n = keys.shape[0]
        parts = []
        for lo in range(0, n, self.chunk):
            idx = np.resize(np.arange(lo, min(lo + self.chunk, n)), self.chunk)
            sc, ks = take(scenarios, idx), keys[idx]
            self.prepare(sc, ks)
            t0 = time.time()
            traj = jax.tree.map(np.asarray, jax.block_until_ready(self._compiled(sc, ks)))
            self.seconds += time.time() - t0
            self.episodes += self.chunk
            parts.append(take(traj, slice(0, min(self.chunk, n - lo))))
        return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)

    @property
    def seconds_per_episode(self) -> float:
        return self.seconds / max(self.episodes, 1)
