"""How the closed loop's forward-mode tangents grow along an episode (issue 25's NaN).

    python -m benchmarks.tangent_growth --out DIR [--planner shine] [--episodes 50]
        [--steps 200] [--mode jacfwd|jvp] [--set KEY=VALUE ...]

The trajectories of `--episodes` episodes of the benchmark scenario (seed 0, the kinematic
plant, the whole episode: no truncation) are differentiated in forward mode with respect to
the `shine sensitivity` parameters (log space): `--mode jacfwd` takes every parameter's tangent
at once (jax.jacfwd, as `shine sensitivity` does), `--mode jvp` one jax.jvp along the sum of
the parameters' directions. Per parameter (jacfwd) or for the direction (jvp), over the
episodes: the median and largest log10 |d robot position / d theta| (m) at a few steps, the
share of episodes where it passes 1e3 or is not finite, and the median step where it first
passes 1e3. Bounded tangents (below a few metres per unit of log parameter over 10 s) are what
a well-behaved loop gives; growth to 1e3 and beyond is a numerical fault, not the crowd.
Writes DIR/tangent_growth.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from shine_jax.kinds import KINDS

REPORT_STEPS = (20, 50, 75, 100, 150, 200)
_BIG = 3.0  # log10 of the tangent size counted as divergent


def _log_norm(tangent: np.ndarray) -> np.ndarray:
    """log10 |tangent of the robot position| (..., S+1); non-finite as +inf, 0 as -30."""
    with np.errstate(all="ignore"):
        g = np.log10(np.linalg.norm(tangent[..., :2], axis=-1))
    return np.where(np.isnan(g), np.inf, np.maximum(g, -30.0))


def summarize(g: np.ndarray) -> dict:
    """Summary of one direction's log10 tangent sizes g (E, S+1)."""
    steps = [s for s in REPORT_STEPS if s < g.shape[1]] + [g.shape[1] - 1]
    over = g > _BIG
    first = [int(np.argmax(row)) for row in over if row.any()]
    finite = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
    return {"median_log10": {s: finite(np.median(g[:, s])) for s in steps},
            "max_log10": {s: finite(np.max(g[:, s])) for s in steps},
            "share_over_1e3": float(np.mean(over[:, -1])),
            "share_not_finite": float(np.mean(~np.isfinite(g[:, -1]))),
            "median_first_step_over_1e3": float(np.median(first)) if first else None}


def run(tree, *, mode: str, weights: str | None = None) -> dict:
    """{direction: summary} for a resolved config tree (shine_cli.config.Config)."""
    import jax
    import jax.numpy as jnp

    from shine_jax.planner import Planner
    from shine_lab import diff
    from shine_lab.tune import planner_keys
    from shine_sim import env
    from shine_sim.evaluation import bench

    params = (bench.make_planner("shine", tree.planner, weights=weights).params
              if tree.planner.kind == "shine" else None)
    episode = dataclasses.replace(tree.diff, window=0)
    env_config = dataclasses.replace(tree.env, plant="kinematic", early_exit=False)
    scenarios = env.make_scenarios(tree.scenario, tree.seed, tree.episodes, tree.pedestrians,
                                   layout=tree.layout)
    keys = planner_keys(tree.seed, tree.episodes)
    names = diff.resolve_names(tree.sensitivity.params, tree.planner)
    theta = diff.initial_theta(names, tree.planner, tree.env)

    def pose(th, scenario, key):
        tunable, cfg = diff.apply_theta(th, tree.planner, env_config)
        planner = Planner(tree.planner, params, tunable=tunable)
        return diff.episode_rows(planner, scenario, cfg, key, episode)[0]

    if mode == "jacfwd":
        f = jax.vmap(lambda s, k: jax.jacfwd(lambda th: pose(th, s, k))(theta))
        tangents = jax.device_get(jax.jit(f)(scenarios, keys))
        return {n: summarize(_log_norm(np.asarray(tangents[n]))) for n in names}
    direction = {n: jnp.ones(()) for n in names}
    f = jax.vmap(lambda s, k: jax.jvp(lambda th: pose(th, s, k), (theta,), (direction,))[1])
    return {"sum of directions": summarize(_log_norm(np.asarray(jax.jit(f)(scenarios, keys))))}


def main(argv=None) -> int:
    from shine_cli import config
    from shine_jax import overrides

    p = argparse.ArgumentParser(prog="python -m benchmarks.tangent_growth",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--planner", default="shine", choices=KINDS)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--steps", type=int, default=200, help="diff.steps: control periods")
    p.add_argument("--mode", default="jacfwd", choices=("jacfwd", "jvp"))
    p.add_argument("--weights", help="a SHINE checkpoint (default: the shipped network)")
    overrides.add_arguments(p)
    args = p.parse_args(argv)
    import jax

    tree = config.resolve(args, config.bench_base(), values={
        "planner.kind": args.planner, "episodes": args.episodes, "diff.steps": args.steps})
    t0 = time.time()
    result = {"mode": args.mode, "planner": args.planner, "episodes": args.episodes,
              "steps": args.steps, "device": jax.devices()[0].device_kind,
              "date": time.strftime("%Y-%m-%d"),
              "directions": run(tree, mode=args.mode, weights=args.weights)}
    result["seconds"] = round(time.time() - t0, 1)
    for name, row in result["directions"].items():
        print(f"{name:<20} share over 1e3 {row['share_over_1e3']:.2f}, not finite "
              f"{row['share_not_finite']:.2f}, median log10 at the end "
              f"{list(row['median_log10'].values())[-1]}")
    from shine_sim.evaluation import metrics

    metrics.write_json(result, args.out / "tangent_growth.json")
    print(f"wrote {args.out}/tangent_growth.json ({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
