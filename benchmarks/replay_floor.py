"""How often the recorded humans of the replays themselves come closer than the robot may.

    python -m benchmarks.replay_floor --out DIR [--set replay.KEY=VALUE ...]

For every ETH/UCY track that passes the replay screen (`shine_train.replay_scenarios`, the config
tree's `replay` section), the replaced human's own least centre distance to anyone else at the
same control row of its episode (`ReplaySet.human_nearest`), against the closed loop's contact
distance (`env.robot_radius + env.pedestrian_radius`). A human below it walked closer to someone
than the robot's body allows: following that person's way is a contact, so these episodes set a
floor under what a planner can be asked for in the replays (not a bound: the robot may find
another way, or wait). Per scene and pooled, with Wilson intervals. Host-side numpy; seconds.
Writes DIR/replay_floor.json (with "config", the resolved tree, and the commit).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def floor(scenes, *, replay_config, contact_distance: float, data_dir=None) -> dict:
    """{scene: {n, k, rate, ci95, median_nearest}} and "all" (pooled) for `scenes`."""
    from shine_sim.evaluation import stats
    from shine_train import replay_scenarios as rs

    def cell(nearest: np.ndarray) -> dict:
        k, n = int(np.sum(nearest < contact_distance)), int(nearest.size)
        return {"n": n, "k": k, "rate": k / n if n else None,
                "ci95": list(stats.wilson_interval(k, n)),
                "median_nearest": float(np.median(nearest)) if n else None}

    rows, pooled = {}, []
    for scene in scenes:
        nearest = np.asarray(rs.build(scene, data_dir=data_dir, config=replay_config)
                             .human_nearest, np.float64)
        rows[scene] = cell(nearest)
        pooled.append(nearest)
    rows["all"] = cell(np.concatenate(pooled))
    return rows


def main(argv=None) -> int:
    from shine_cli.config import add_config_arguments, config_dict, resolve

    parser = argparse.ArgumentParser(prog="python -m benchmarks.replay_floor",
                                     description=__doc__.split("\n\n")[0],
                                     epilog="the screen is the config tree's replay section, the "
                                     "contact distance env.robot_radius + env.pedestrian_radius")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--scenes", default="eth,hotel,univ,zara1,zara2",
                        help="comma-separated ETH/UCY scenes")
    parser.add_argument("--data-dir", default=None, help="ETH/UCY directory (default: "
                        "$SHINE_DATA)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    tree = resolve(args)

    from shine_jax.errors import DataError
    from shine_sim import provenance
    from shine_sim.evaluation.metrics import write_json
    from shine_train import eth_ucy

    scenes = [s for s in args.scenes.split(",") if s]
    try:
        eth_ucy.resolve_data_dir(args.data_dir)
        distance = tree.env.robot_radius + tree.env.pedestrian_radius
        rows = floor(scenes, replay_config=tree.replay, contact_distance=distance,
                     data_dir=args.data_dir)
    except (OSError, ValueError, KeyError, DataError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    result = {"scenes": rows, "contact_distance": distance, "config": config_dict(tree),
              "run": {"commit": provenance.commit()}}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(result, args.out / "replay_floor.json")
    for scene, c in rows.items():
        print(f"{scene:6s} {c['k']:4d} / {c['n']:4d} humans closer than {distance:.3f} m to "
              f"someone: {c['rate']:.3f} [{c['ci95'][0]:.3f}, {c['ci95'][1]:.3f}]")
    print(f"wrote {args.out / 'replay_floor.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
