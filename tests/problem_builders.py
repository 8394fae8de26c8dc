"""Hand-made Table I planning problems shared by the candidate tests."""

import numpy as np

from shine_train import problems

GOAL = np.array([6.0, 0.0])  # m, reached in problems.FUTURE steps of 0.4 s: 1.25 m/s along +x
DT = 0.4  # s, ETH/UCY's frame interval


def straight_problem(neighbour=(3.0, 30.0)) -> problems.Problems:
    """One problem: the human walks straight to GOAL at constant speed; one standing neighbour
    at `neighbour` (default 30 m to the side: outside the sampling box, so every path is in one
    class)."""
    n = problems.FUTURE
    v = GOAL / (n * DT)
    hist = (np.arange(-7, 1)[:, None] * DT) * v
    fut = (np.arange(n + 1)[:, None] * DT) * v
    nb = np.asarray(neighbour, np.float32)
    f32 = lambda a: np.array(a, np.float32)  # noqa: E731
    return problems.Problems(
        robot_history=f32(hist[None]), robot_future=f32(fut[None]), start_velocity=f32(v[None]),
        neighbour_history=f32(np.broadcast_to(nb, (1, 1, 8, 2))),
        neighbour_present=np.ones((1, 1, 8), bool),
        neighbour_future=f32(np.broadcast_to(nb, (1, 1, n + 1, 2))),
        neighbour_mask=np.ones((1, 1), bool),
        goals=f32((GOAL + problems.GOAL_OFFSETS)[None]),
        source=np.zeros((1, 3), np.int64), rotation=np.zeros(1, np.float32),
        n_truncated=np.zeros(1, np.int64))
