"""shine_sim.evaluation.figures: each figure draws its data (the expected lines, segments, bars,
patches and labels on each axes of the figure it saves) and the PNG it writes is a picture, not a
blank
canvas. Tiny inputs, Agg canvas. (Render time is a benchmark's business, not a test's.)"""

from __future__ import annotations

import os

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.image import imread
from matplotlib.patches import Circle, Rectangle
from test_metrics import crossing, result_doc, straight

from shine_sim.evaluation import figures
from shine_sim.evaluation.reports import METRIC_LABELS
from shine_sim.social_force import CORRIDOR_WALLS

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def saved(monkeypatch):
    """The Figure objects the figure functions save, in order (figures._save still writes)."""
    figs = []
    original = figures._save

    def keep(fig, path):
        figs.append(fig)
        return original(fig, path)

    monkeypatch.setattr(figures, "_save", keep)
    return figs


def check_png(path, min_ink: float = 0.01):
    """A PNG file (no temporary left) whose pixels are not uniform: grey-level standard
    deviation above 0.05 and at least min_ink of the pixels away from the white background."""
    with open(path, "rb") as f:
        assert f.read(8) == PNG
    assert not [n for n in os.listdir(os.path.dirname(path)) if n.startswith(".tmp_")]
    grey = imread(path)[..., :3].mean(-1)  # floats in [0, 1]
    assert grey.std() > 0.05, grey.std()
    assert np.mean(grey < 0.95) > min_ink, np.mean(grey < 0.95)


def test_check_png_rejects_a_blank_figure(tmp_path):
    """A blank canvas fails check_png. (Empty axes pass it, frame and ticks being ink: the
    artist counts below catch those.)"""
    bare = figures._new_figure(4.0, 3.0)
    with pytest.raises(AssertionError):
        check_png(figures._save(bare, tmp_path / "bare.png"))


def test_trajectories(tmp_path, saved):
    trajs = {"social_force": straight(end_step=120, reached=False, collided=True),
             "shine": crossing(True), "lmpcc": straight()}
    path = figures.trajectories(trajs, tmp_path / "traj.png")
    check_png(path)
    (fig,) = saved
    *rows, colorbar = fig.axes  # one row per planner, then the time colour bar
    assert len(rows) == 3 and colorbar.get_ylabel() == "t (s)"
    walls = len(CORRIDOR_WALLS)
    # walls + (path, last position) per present pedestrian + start + goal + the outcome marker
    expected = {"social_force": (walls + 2 * 3 + 2 + 1, 120, "collision at t = 6.00 s"),
                "shine": (walls + 2 * 2 + 2 + 1, 200, "success at t = 10.00 s"),
                "lmpcc": (walls + 2 * 3 + 2 + 1, 200, "success at t = 10.00 s")}
    for ax, (name, (lines, segments, title)) in zip(rows, expected.items(), strict=True):
        assert len(ax.lines) == lines, name
        (robot,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        assert len(robot.get_segments()) == segments, name  # the robot's path, one per period
        assert ax.get_title().endswith(title), (name, ax.get_title())
        np.testing.assert_allclose(robot.get_segments()[0][0], [0.0 if name != "shine" else
                                                                10.0, 0.0], atol=1e-6)
    labels = [t.get_text() for t in rows[0].get_legend().get_texts()]
    assert labels == ["start", "goal", "collision"]


def test_metric_bars(tmp_path, saved):
    doc = result_doc()
    path = figures.metric_bars(doc, tmp_path / "bars.png")
    check_png(path)
    (fig,) = saved
    names = list(doc["planners"])
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert len(shown) == 2 + 7  # success and collision rates, the seven motion metrics
    for ax in shown:
        bars = [p for p in ax.patches if isinstance(p, Rectangle)]
        assert len(bars) == len(names), ax.get_title()
    rates = {ax.get_title(): ax for ax in shown[:2]}
    heights = [b.get_height() for b in rates[METRIC_LABELS["success_rate"]].patches]
    np.testing.assert_allclose(heights, [doc["planners"][n]["success_rate"] for n in names])
    assert max(heights) > 0.5 and heights[-1] == 0.0  # "never" succeeds
    (length,) = [ax for ax in shown
                 if ax.get_title() == METRIC_LABELS["path_length"] + " (relative)"]
    np.testing.assert_allclose(
        [b.get_height() for b in length.patches],
        [doc["planners"][n]["relative"]["path_length"] or 0.0 for n in names])
    assert length.lines  # the dashed reference line at 1


@pytest.mark.parametrize("dt", [None, 0.2])
def test_guidance_classes(tmp_path, dt, saved):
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
    path = figures.guidance_classes(start, goal, obstacles, paths=paths, valid=valid, h=h,
                                    path=tmp_path / f"classes_{dt}.png", dt=dt)
    check_png(path)
    (fig,) = saved
    space_time, top = fig.axes
    assert space_time.get_title() == "space-time: 3 classes of 3 valid paths"
    assert space_time.get_zlabel() == ("t (s)" if dt else "step k")
    assert len(space_time.lines) == m + 3  # the pedestrians' wires, the valid paths
    assert len(space_time.collections) == m + 2  # their tubes; start and goal markers
    assert len(top.lines) == m + 3 + 2  # pedestrians, valid paths, start, goal
    assert len([p for p in top.patches if isinstance(p, Circle)]) == m
    drawn = [line.get_xydata() for line in top.lines[m:m + 3]]
    for xy, want in zip(drawn, paths[valid], strict=True):
        np.testing.assert_allclose(xy, want)  # the valid paths themselves, not the invalid one
    labels = [t.get_text() for t in top.get_legend().get_texts()]
    assert labels == ["class 0 (h: o0:+1)", "class 1 (h: o1:-1)", "class 2 (h = 0)", "start",
                      "goal"]
