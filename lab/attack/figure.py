"""The figure of the failures found."""

from __future__ import annotations

import numpy as np


def failures_figure(trajs: list, labels: list[str], who: list[int], path, walls=(),
                    dt: float = 0.05) -> str:
    """A few validated failures, one row each: the robot's path (coloured by time), every
    pedestrian faint (a dot at its start), the colliding one in red, the collision marked."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    from shine_sim.evaluation import figures

    n = max(len(trajs), 1)
    fig = figures._new_figure(12.0, 0.8 + 2.6 * n)
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    if not trajs:
        axes[0].text(0.5, 0.5, "no validated failures", ha="center", va="center")
        axes[0].set_axis_off()
        return figures._save(fig, path)
    for ax, traj, label, p in zip(axes, trajs, labels, who, strict=False):
        end = int(traj.end_step)
        pose = np.asarray(traj.robot_pose)[: end + 1]
        peds = np.asarray(traj.pedestrian_positions)[: end + 1]
        mask = np.asarray(traj.pedestrian_mask, bool)
        for x0, y0, x1, y1 in walls:
            ax.plot([x0, x1], [y0, y1], color="k", lw=2)
        for i in np.flatnonzero(mask):
            red = i == p
            ax.plot(peds[:, i, 0], peds[:, i, 1], color="tab:red" if red else "0.5",
                    lw=1.6 if red else 0.8, alpha=1.0 if red else 0.4)
            ax.plot(peds[0, i, 0], peds[0, i, 1], "o", color="tab:red" if red else "0.5",
                    ms=3, alpha=0.8)  # the start
        xy = pose[:, :2]
        if len(xy) > 1:
            segs = np.stack([xy[:-1], xy[1:]], 1)
            lc = LineCollection(segs, cmap="viridis", linewidths=2.0)
            lc.set_array(np.arange(len(xy) - 1) * dt)
            ax.add_collection(lc)
        ax.add_patch(Circle(tuple(xy[-1]), 0.325, fill=False, color="tab:blue"))
        ax.add_patch(Circle(tuple(peds[-1, p]), 0.2, fill=False, color="tab:red"))
        ax.plot(xy[-1, 0], xy[-1, 1], "X", color="tab:red", ms=9)
        ax.set_title(f"{label} (t = {end * dt:.2f} s)", fontsize=10)
        ax.set_aspect("equal")
        if walls:
            xs = [w[0] for w in walls] + [w[2] for w in walls]
            ys = [w[1] for w in walls] + [w[3] for w in walls]
            ax.set_xlim(min(xs) - 0.5, max(xs) + 0.5)
            ax.set_ylim(min(ys) - 0.5, max(ys) + 0.5)
        else:
            pts = np.concatenate([xy, peds[:, p]])
            lo, hi = pts.min(0), pts.max(0)
            ax.set_xlim(lo[0] - 2, hi[0] + 2)
            ax.set_ylim(lo[1] - 2, hi[1] + 2)
        ax.set_ylabel("y (m)")
    axes[-1].set_xlabel("x (m)")
    return figures._save(fig, path)
