"""Planning problems from ETH/UCY recordings (docs/reference.md, 'Training problems').

Every pedestrian at every frame with a full window (present for the 8 history observations up to
and including the current frame and the 12 future frames) plays the robot. Each problem is in that
pedestrian's own frame: origin at its current position, +x along its current velocity (the backward
difference over the last 0.4 s; where it stood still, the last non-zero displacement of its
history, else the world frame's orientation). Obstacles are all other pedestrians present at the
current frame within 10 m, nearest first, up to a fixed capacity (default 80, more than any
ETH/UCY frame has), with their history and their recorded futures; where a track ends (or has a
gap) inside the future window it is filled at constant velocity from its last two known positions.
The goal is the human's last future position, plus four goals at (+-0.5, +-0.5) m around it.

Arrays are numpy (host side), shaped for batching under jit: B problems, H = 8 history steps,
F = 12 future steps (F + 1 points with the current one), M neighbour slots.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from shine_train.eth_ucy import DT, Recording

HISTORY = 8
FUTURE = 12
RADIUS = 0.45  #: pedestrian radius (m) used as the obstacle radius for training data
NEIGHBOUR_RANGE = 10.0  #: metres
GOAL_OFFSETS = np.array([[0.0, 0.0], [0.5, 0.5], [0.5, -0.5], [-0.5, 0.5], [-0.5, -0.5]])


@dataclasses.dataclass(frozen=True)
class Problems:
    """A batch of B planning problems in each robot's own frame (metres, dt = 0.4 s).

    robot_history (B, H, 2), last row the origin; robot_future (B, F+1, 2), the human's recorded
    path from the current position (row 0, the origin); start_velocity (B, 2);
    neighbour_history (B, M, H, 2) with neighbour_present (B, M, H) bool;
    neighbour_future (B, M, F+1, 2) (row 0 the current position; constant-velocity fill);
    neighbour_mask (B, M) bool; goals (B, 5, 2); source (B, 3) int [recording index, frame,
    track id]; rotation (B,) heading (rad) of the agent frame in the world; n_truncated (B,) int,
    neighbours within range left out for lack of slots.
    """

    robot_history: np.ndarray
    robot_future: np.ndarray
    start_velocity: np.ndarray
    neighbour_history: np.ndarray
    neighbour_present: np.ndarray
    neighbour_future: np.ndarray
    neighbour_mask: np.ndarray
    goals: np.ndarray
    source: np.ndarray
    rotation: np.ndarray
    n_truncated: np.ndarray

    def __len__(self) -> int:
        return len(self.robot_history)

    def take(self, index) -> Problems:
        """A sub-batch (index: slice, integer array or boolean mask)."""
        return Problems(**{f.name: getattr(self, f.name)[index]
                           for f in dataclasses.fields(self)})

    @staticmethod
    def concatenate(parts: list[Problems]) -> Problems:
        return Problems(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                           for f in dataclasses.fields(Problems)})


def full_windows(present: np.ndarray, history: int = HISTORY, future: int = FUTURE) -> np.ndarray:
    """(T, P) bool: the track is present at t-history+1 .. t+future."""
    t_len = present.shape[0]
    c = np.concatenate([np.zeros((1, present.shape[1]), np.int64), np.cumsum(present, 0)])
    out = np.zeros_like(present)
    lo, hi = history - 1, t_len - future
    if hi > lo:
        t = np.arange(lo, hi)
        out[lo:hi] = (c[t + future + 1] - c[t - history + 1]) == history + future
    return out


def _fill_constant_velocity(pos: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Fill absent steps of pos (n, S, 2) from the last two known steps (present[:, 0] True)."""
    pos = pos.copy()
    last = pos[:, 0].copy()
    vel = np.zeros_like(last)
    for k in range(1, pos.shape[1]):
        here = present[:, k]
        vel = np.where(here[:, None], pos[:, k] - last, vel)
        pos[:, k] = np.where(here[:, None], pos[:, k], last + vel)
        last = pos[:, k]
    return pos


def _heading(history: np.ndarray) -> np.ndarray:
    """Heading (n,) from the last non-zero displacement of history (n, H, 2); 0 if none."""
    disp = np.diff(history, axis=1)[:, ::-1]  # most recent first
    moving = np.linalg.norm(disp, axis=-1) > 1e-3
    first = np.argmax(moving, axis=1)
    d = disp[np.arange(len(disp)), first]
    return np.where(moving.any(1), np.arctan2(d[:, 1], d[:, 0]), 0.0)


def _windows_in(rec: Recording, frames: tuple[int | None, int | None]) -> np.ndarray:
    """(T, P) bool: full windows whose current frame lies in [frames)."""
    windows = full_windows(rec.present, HISTORY, FUTURE)
    lo = 0 if frames[0] is None else int(np.searchsorted(rec.frames, frames[0]))
    hi = rec.n_frames if frames[1] is None else int(np.searchsorted(rec.frames, frames[1]))
    windows[:lo] = False
    windows[hi:] = False
    return windows


def count_problems(rec: Recording, frames: tuple[int | None, int | None] = (None, None)) -> int:
    """How many problems from_recording(rec, frames=frames) gives (cheap: no arrays built)."""
    return int(_windows_in(rec, frames).sum())


def from_recording(rec: Recording, index: int = 0, *, max_neighbours: int = 80,
                   frames: tuple[int | None, int | None] = (None, None),
                   select: np.ndarray | None = None) -> Problems:
    """All full-window problems of one recording whose current frame lies in [frames).

    select: sorted indices into that list (as from count_problems) to build only those.
    """
    h, f = HISTORY, FUTURE
    pos, present = rec.positions.astype(np.float64), rec.present
    t_idx, p_idx = np.nonzero(_windows_in(rec, frames))
    if select is not None:
        t_idx, p_idx = t_idx[select], p_idx[select]
    n = len(t_idx)
    m = max_neighbours
    out = {
        "robot_history": np.zeros((n, h, 2)), "robot_future": np.zeros((n, f + 1, 2)),
        "neighbour_history": np.zeros((n, m, h, 2)),
        "neighbour_present": np.zeros((n, m, h), bool),
        "neighbour_future": np.zeros((n, m, f + 1, 2)), "neighbour_mask": np.zeros((n, m), bool),
        "n_truncated": np.zeros(n, np.int64),
    }
    hist_steps = np.arange(-h + 1, 1)
    fut_steps = np.arange(0, f + 1)
    for i, (t, p) in enumerate(zip(t_idx, p_idx, strict=True)):
        others = np.flatnonzero(present[t])
        others = others[others != p]
        dist = np.linalg.norm(pos[t, others] - pos[t, p], axis=-1)
        order = np.argsort(dist, kind="stable")
        near = others[order][dist[order] < NEIGHBOUR_RANGE]
        out["n_truncated"][i] = max(0, len(near) - m)
        near = near[:m]
        k = len(near)
        out["robot_history"][i] = pos[t + hist_steps, p]
        out["robot_future"][i] = pos[t + fut_steps, p]
        ht = np.clip(t + hist_steps, 0, rec.n_frames - 1)
        out["neighbour_history"][i, :k] = np.swapaxes(pos[ht][:, near], 0, 1)
        out["neighbour_present"][i, :k] = np.swapaxes(present[ht][:, near], 0, 1) & (
            t + hist_steps >= 0)[None]
        ft = np.clip(t + fut_steps, 0, rec.n_frames - 1)
        fut_present = np.swapaxes(present[ft][:, near], 0, 1) & (t + fut_steps < rec.n_frames)
        out["neighbour_future"][i, :k] = _fill_constant_velocity(
            np.swapaxes(pos[ft][:, near], 0, 1), fut_present)
        out["neighbour_mask"][i, :k] = True
    return _to_agent_frame(out, index, rec, t_idx, p_idx)


def _to_agent_frame(out: dict, index: int, rec: Recording, t_idx, p_idx) -> Problems:
    origin = out["robot_history"][:, -1].copy()
    theta = _heading(out["robot_history"])
    c, s = np.cos(theta), np.sin(theta)
    rot = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # world -> agent

    def to_agent(x, mask=None):
        shape = x.shape
        flat = x.reshape(len(x), int(np.prod(shape[1:-1])), 2) - origin[:, None]  # n may be 0
        y = np.einsum("bij,bnj->bni", rot, flat).reshape(shape)
        if mask is not None:
            y = np.where(mask[..., None], y, 0.0)
        return y

    hist = to_agent(out["robot_history"])
    nb_mask = out["neighbour_mask"]
    vel = (hist[:, -1] - hist[:, -2]) / DT
    future = to_agent(out["robot_future"])
    return Problems(
        robot_history=hist.astype(np.float32),
        robot_future=future.astype(np.float32),
        start_velocity=vel.astype(np.float32),
        neighbour_history=to_agent(out["neighbour_history"],
                                   out["neighbour_present"]).astype(np.float32),
        neighbour_present=out["neighbour_present"],
        neighbour_future=to_agent(out["neighbour_future"],
                                  np.broadcast_to(nb_mask[..., None],
                                                  out["neighbour_future"].shape[:-1])
                                  ).astype(np.float32),
        neighbour_mask=nb_mask,
        goals=(future[:, -1:, :] + GOAL_OFFSETS[None]).astype(np.float32),
        source=np.stack([np.full(len(t_idx), index), rec.frames[t_idx], rec.track_ids[p_idx]],
                        -1).astype(np.int64),
        rotation=theta.astype(np.float32),
        n_truncated=out["n_truncated"],
    )


def human_h(problems: Problems):
    """H_ref (B, M) of each human's recorded future against its neighbours (masked entries 0)."""
    import jax.numpy as jnp

    from shine_jax.homology import h_signature

    h = h_signature(jnp.asarray(problems.robot_future), jnp.asarray(problems.neighbour_future))
    return jnp.where(jnp.asarray(problems.neighbour_mask), h, 0.0)


def class_labels(h_candidates, h_human, neighbour_mask, kind: str = "mse"):
    """Label y_g of each candidate (..., K) from H vectors (..., K, M) and the human's (..., M).

    kind "mse" (the paper): mean over present neighbours of (h_g - h_human)^2;
    kind "sqrt_l1" (the public code): sqrt(sum_i |h_g - h_human|). 0 for the human's own class.
    """
    import jax.numpy as jnp

    diff = (h_candidates - h_human[..., None, :]) * neighbour_mask[..., None, :]
    if kind == "mse":
        n = jnp.maximum(jnp.sum(neighbour_mask, -1), 1)[..., None]
        return jnp.sum(diff**2, -1) / n
    if kind == "sqrt_l1":
        return jnp.sqrt(jnp.sum(jnp.abs(diff), -1))
    raise ValueError(f"unknown label kind {kind!r} (expected 'mse' or 'sqrt_l1')")
