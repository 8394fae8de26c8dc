"""shine_sim.figures: each figure renders a non-empty PNG quickly (tiny inputs, Agg canvas)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from test_metrics import crossing, result_doc, straight

from shine_sim import figures

PNG = b"\x89PNG\r\n\x1a\n"


def check_png(path, start):
    elapsed = time.perf_counter() - start
    assert os.path.getsize(path) > 1000
    with open(path, "rb") as f:
        assert f.read(8) == PNG
    assert not [n for n in os.listdir(os.path.dirname(path)) if n.startswith(".tmp_")]
    assert elapsed < 5.0, f"{elapsed:.2f} s"  # target < 3 s (about 1 s on 2 CPU cores); slack


def test_trajectories(tmp_path):
    trajs = {"social_force": straight(end_step=120, reached=False, collided=True),
             "shine": crossing(True), "lmpcc": straight()}
    start = time.perf_counter()
    path = figures.trajectories(trajs, tmp_path / "traj.png")
    check_png(path, start)


def test_metric_bars(tmp_path):
    start = time.perf_counter()
    path = figures.metric_bars(result_doc(), tmp_path / "bars.png")
    check_png(path, start)


@pytest.mark.parametrize("dt", [None, 0.2])
def test_guidance_classes(tmp_path, dt):
    rng = np.random.default_rng(0)
    n, m, k = 12, 3, 4
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    start, goal = np.array([0.0, 0.0]), np.array([8.0, 0.0])
    obstacles = np.stack([np.array([4.0 + i, 2.0 - 2.0 * i])[None] + s * np.array([0.0, 2.0])
                          + 0.05 * rng.standard_normal((n + 1, 2)) for i in range(m)])
    offsets = np.array([3.0, -3.0, 1.0, 0.0])[:, None, None]
    bend = offsets * np.sin(np.pi * s)[None] * np.array([0.0, 1.0])
    paths = start + s * (goal - start) + bend
    valid = np.array([True, True, True, False])
    h = np.array([[1, 0, 0], [0, -1, 0], [0, 0, 0], [0, 0, 0]], float)
    assert paths.shape == (k, n + 1, 2)
    begin = time.perf_counter()
    path = figures.guidance_classes(start, goal, obstacles, paths=paths, valid=valid, h=h,
                                    path=tmp_path / f"classes_{dt}.png", dt=dt)
    check_png(path, begin)
