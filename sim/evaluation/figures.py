"""Benchmark figures (matplotlib, Agg canvas, no display); each writes one PNG atomically.

- `trajectories`: one row per planner, the robot's path coloured by time, pedestrians faint,
  start / goal / collision markers and the corridor walls (episode rows as in
  `shine_sim.evaluation.metrics`).
- `metric_bars`: Table II as bar charts (rates absolute, other metrics relative to the reference
  planner) with the 95% intervals of `shine_sim.evaluation.metrics.results_json` as error bars.
- `passing_bars`: fractions passed behind, grouped bars per encounter group and one bar per
  source (e.g. human / J_len / network), 95% error bars, a dashed line at 0.5.
- `guidance_classes`: a Fig. 1-style picture of one planning problem: the space-time (x, y, t)
  view with the pedestrians as tubes and the K guidance paths coloured by homology class, and a
  top-down (x, y) panel.

Figures are built on `matplotlib.figure.Figure` with an Agg canvas (no pyplot, no global
backend state), so importing this module never opens a display.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from shine_jax import atomic
from shine_sim.evaluation.metrics import (
    METRIC_LABELS,
    MOTION_METRICS,
    PLANNER_LABELS,
    RATE_METRICS,
    valid_rows,
)
from shine_sim.social_force import CORRIDOR_WALLS


def _new_figure(width: float, height: float, dpi: int = 100) -> Figure:
    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike) -> str:
    """Write the figure as PNG atomically; returns the path."""
    return os.fspath(atomic.write_with(path, lambda f: fig.savefig(f, format="png"),
                                       binary=True))


def _colour(i: int) -> tuple:
    return colormaps["tab10"](i % 10)


def trajectories(trajs: Mapping[str, Any], path: str | os.PathLike,
                 walls: tuple = CORRIDOR_WALLS, dt: float = 0.05) -> str:
    """Robot and pedestrian paths of one episode per planner, one subplot row per planner.

    trajs: {planner: one-episode Trajectory-like object}; walls: segments (x0, y0, x1, y1) m;
    dt (s): control period of the time colour scale. Returns path.
    """
    names = list(trajs)
    rows_of = {name: np.asarray(valid_rows(np.asarray(trajs[name].active),
                                           np.asarray(trajs[name].end_step))) for name in names}
    t_max = max([(int(r.sum()) - 1) * dt for r in rows_of.values()] + [dt])  # shared colour scale
    # The view: the walls, else the robots' paths and goals (+2 m along, +-5 m across), shared.
    xs = [w[0] for w in walls] + [w[2] for w in walls]
    ys = [w[1] for w in walls] + [w[3] for w in walls]
    if xs:
        view = (min(xs) - 0.5, max(xs) + 0.5, min(ys) - 0.5, max(ys) + 0.5)
    elif names:
        pts = np.concatenate([np.concatenate([np.asarray(trajs[n].robot_pose)[rows_of[n], :2],
                                              np.asarray(trajs[n].goal).reshape(1, 2)])
                              for n in names])
        lo, hi = pts.min(0), pts.max(0)
        view = (lo[0] - 2.0, hi[0] + 2.0, lo[1] - 5.0, hi[1] + 5.0)
    else:
        view = (-1.0, 1.0, -1.0, 1.0)
    # Row height from the view's aspect (the corridor: about 2.4 in per row).
    row = float(np.clip(0.5 + 11.0 * (view[3] - view[2]) / (view[1] - view[0]), 1.6, 6.0))
    fig = _new_figure(12.0, 0.6 + row * max(len(names), 1))
    axes = fig.subplots(max(len(names), 1), 1, squeeze=False)[:, 0]
    mappable = None
    for ax, name in zip(axes, names, strict=False):
        traj, rows = trajs[name], rows_of[name]
        pose = np.asarray(traj.robot_pose)[rows]
        peds = np.asarray(traj.pedestrian_positions)[rows]
        mask = np.asarray(traj.pedestrian_mask, bool)
        for x0, y0, x1, y1 in walls:
            ax.plot([x0, x1], [y0, y1], color="k", lw=2)
        for i in np.flatnonzero(mask):
            ax.plot(peds[:, i, 0], peds[:, i, 1], color="0.5", lw=0.8, alpha=0.35)
            ax.plot(peds[-1, i, 0], peds[-1, i, 1], "o", color="0.5", ms=3, alpha=0.5)
        xy = pose[:, :2]
        times = np.arange(len(xy)) * dt
        if len(xy) > 1:
            segs = np.stack([xy[:-1], xy[1:]], 1)
            lc = LineCollection(segs, cmap="viridis", linewidths=2.0)
            lc.set_array(times[:-1])
            lc.set_clim(0.0, t_max)
            ax.add_collection(lc)
            mappable = lc
        ax.plot(xy[0, 0], xy[0, 1], "s", color="tab:blue", ms=6, label="start")
        goal = np.asarray(traj.goal)
        ax.plot(goal[0], goal[1], "*", color="tab:green", ms=12, label="goal")
        if bool(np.asarray(traj.collided)):
            ax.plot(xy[-1, 0], xy[-1, 1], "X", color="tab:red", ms=10, label="collision")
            outcome = "collision"
        elif bool(np.asarray(traj.reached_goal)):
            ax.plot(xy[-1, 0], xy[-1, 1], "o", mfc="none", mec="tab:green", ms=10,
                    label="goal reached")
            outcome = "success"
        else:
            outcome = "timeout"
        ax.set_title(f"{PLANNER_LABELS.get(name, name)}: {outcome} at t = "
                     f"{(len(xy) - 1) * dt:.2f} s", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlim(view[0], view[1])
        ax.set_ylim(view[2], view[3])
        ax.set_ylabel("y (m)")
        ax.legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("x (m)")
    if mappable is not None:
        fig.colorbar(mappable, ax=list(axes), label="t (s)", fraction=0.02, pad=0.01,
                     aspect=40)
    return _save(fig, path)


def _relative_error(entry: Mapping[str, Any], metric: str) -> tuple[float, float, float]:
    """(value, lower error, upper error) on the relative scale; NaNs when unknown."""
    value = entry["relative"].get(metric)
    absolute = entry.get(metric)
    lo, hi = entry["ci95"].get(metric) or (None, None)
    if value is None:
        return math.nan, math.nan, math.nan
    if None in (lo, hi, absolute) or absolute == 0:
        return value, 0.0, 0.0
    scale = value / absolute
    return value, max(value - lo * scale, 0.0), max(hi * scale - value, 0.0)


def metric_bars(result_json: Mapping[str, Any], path: str | os.PathLike) -> str:
    """Bar charts of Table II per planner with 95% error bars; returns path.

    result_json: `shine_sim.evaluation.metrics.results_json` output. Rates are absolute; the other
    metrics are relative to the reference planner (dashed line at 1).
    """
    planners = result_json["planners"]
    names = list(planners)
    metrics = [m for m in RATE_METRICS if m != "timeout_rate"] + list(MOTION_METRICS)
    ncols = 3
    nrows = math.ceil(len(metrics) / ncols)
    fig = _new_figure(4.0 * ncols, 2.6 * nrows)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    x = np.arange(len(names))
    colours = [_colour(i) for i in range(len(names))]
    for ax, metric in zip(axes, metrics, strict=False):
        vals, err = [], [[], []]
        for name in names:
            v, lo, hi = _relative_error(planners[name], metric)
            vals.append(v)
            err[0].append(lo)
            err[1].append(hi)
        vals = np.asarray(vals, float)
        err = np.nan_to_num(np.asarray(err, float))
        ax.bar(x, np.nan_to_num(vals), yerr=err, color=colours, capsize=3)
        if metric not in RATE_METRICS:
            ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_title(METRIC_LABELS.get(metric, metric)
                     + ("" if metric in RATE_METRICS else " (relative)"), fontsize=9)
        ax.set_xticks(x, [PLANNER_LABELS.get(n, n) for n in names], fontsize=8, rotation=15)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    return _save(fig, path)


def passing_bars(rows: Mapping[str, Mapping[str, Mapping[str, Any]]],
                 path: str | os.PathLike, title: str = "") -> str:
    """Grouped bars of behind fractions; returns path.

    rows: {source: {group: {"after": fraction or None, "ci95": [lo, hi] or None, "n": int}}}
    (benchmarks.passing_data's report["pooled"]); groups in the first source's order.
    """
    sources = list(rows)
    groups = list(rows[sources[0]])
    fig = _new_figure(1.3 * len(groups) + 2.0, 3.4)
    ax = fig.subplots()
    width = 0.8 / len(sources)
    x = np.arange(len(groups))
    for i, source in enumerate(sources):
        vals, err = [], [[], []]
        for g in groups:
            e = rows[source][g]
            v = np.nan if e["after"] is None else e["after"]
            lo, hi = (v, v) if e["ci95"] is None else e["ci95"]
            vals.append(v)
            err[0].append(v - lo)
            err[1].append(hi - v)
        ax.bar(x + (i - (len(sources) - 1) / 2) * width, np.nan_to_num(vals), width,
               yerr=np.nan_to_num(np.asarray(err, float)), capsize=2, color=_colour(i),
               label=source)
    ax.axhline(0.5, color="k", ls="--", lw=0.8)
    ax.set_xticks(x, [f"{g}\n(n={rows[sources[0]][g]['n']})" for g in groups], fontsize=8)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel("fraction passed behind")
    ax.legend(fontsize=8, ncols=len(sources), loc="upper left")
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path)


def _class_labels(h: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Class index per path (-1 invalid) from equal rounded H_ref rows; the class H vectors."""
    keys, classes = [], np.full(len(valid), -1)
    rounded = np.rint(h).astype(int)
    for k in np.flatnonzero(valid):
        row = rounded[k]
        for c, key in enumerate(keys):
            if np.array_equal(key, row):
                classes[k] = c
                break
        else:
            classes[k] = len(keys)
            keys.append(row)
    return classes, keys


def _h_text(key: np.ndarray) -> str:
    nonzero = [f"o{i}:{v:+d}" for i, v in enumerate(key) if v != 0]
    return "h = 0" if not nonzero else "h: " + ", ".join(nonzero[:4]) + (
        " ..." if len(nonzero) > 4 else "")


def guidance_classes(start: Any, goal: Any, obstacles: Any, *, paths: Any, valid: Any, h: Any,
                     path: str | os.PathLike, radius: float = 0.45,
                     dt: float | None = None) -> str:
    """Fig. 1-style picture of the guidance classes of one planning problem; returns path.

    start, goal (2,) m; obstacles (M, N+1, 2) m (predicted pedestrians); paths (K, N+1, 2) m;
    valid (K,) bool; h (K, M) H_ref values; radius (m) of the pedestrian tubes (0: lines);
    dt (s) the step (time axis in seconds) or None (time axis in steps k).
    """
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    obstacles = np.asarray(obstacles, float).reshape(-1, np.shape(paths)[-2], 2)
    paths, valid = np.asarray(paths, float), np.asarray(valid, bool)
    h = np.asarray(h, float).reshape(len(paths), -1)
    n1 = paths.shape[1]
    t = np.arange(n1) * (dt if dt else 1.0)
    t_label = "t (s)" if dt else "step k"
    classes, keys = _class_labels(h, valid)

    fig = _new_figure(12.0, 5.5)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    theta = np.linspace(0.0, 2 * np.pi, 13)
    for i, obs in enumerate(obstacles):
        if radius > 0:
            xs = obs[:, 0, None] + radius * np.cos(theta)[None]
            ys = obs[:, 1, None] + radius * np.sin(theta)[None]
            ts = np.broadcast_to(t[:, None], xs.shape)
            ax3.plot_surface(xs, ys, ts, color="0.55", alpha=0.25, linewidth=0, shade=False)
        ax3.plot(obs[:, 0], obs[:, 1], t, color="0.35", lw=1.0)
        ax2.plot(obs[:, 0], obs[:, 1], color="0.5", lw=1.0, alpha=0.7)
        ax2.add_patch(_circle(obs[0], radius))
        if n1 > 1:
            ax2.annotate("", xy=obs[-1], xytext=obs[-2],
                         arrowprops={"arrowstyle": "->", "color": "0.4"})
        ax2.text(obs[0, 0], obs[0, 1], f"o{i}", fontsize=7, color="0.3")
    for c, key in enumerate(keys):
        members = np.flatnonzero(classes == c)
        for j, k in enumerate(members):
            lab = f"class {c} ({_h_text(key)})" if j == 0 else None
            ax3.plot(paths[k, :, 0], paths[k, :, 1], t, color=_colour(c), lw=2.2, label=lab)
            ax2.plot(paths[k, :, 0], paths[k, :, 1], color=_colour(c), lw=2.2, label=lab)
    ax2.plot(*start, "s", color="k", ms=7, label="start")
    ax2.plot(*goal, "*", color="tab:green", ms=13, label="goal")
    ax3.scatter([start[0]], [start[1]], [0.0], color="k", marker="s", s=30)
    ax3.scatter([goal[0]], [goal[1]], [t[-1]], color="tab:green", marker="*", s=80)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel(t_label)
    ax3.set_title(f"space-time: {len(keys)} classes of {int(valid.sum())} valid paths",
                  fontsize=10)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.set_title("top-down", fontsize=10)
    ax2.legend(fontsize=7, loc="best")
    return _save(fig, path)


def _circle(centre: np.ndarray, radius: float) -> Circle:
    return Circle(tuple(centre), max(radius, 0.05), fc="0.8", ec="0.4", alpha=0.6)
