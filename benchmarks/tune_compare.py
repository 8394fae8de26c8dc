"""The tuned thetas of several `shine tune` runs side by side on the same held-out episodes.

    python -m benchmarks.tune_compare DIR_A/tune.json [DIR_B/tune.json ...] --out FILE \
        [--episodes 64]

Issue 39 item 2 asks for the estimators (pathwise, smoothed, mixed) against the gradient-free
runs ((1+1)-ES, CMA-ES) at measured cost on the same seeds. Each tune.json holds its runs'
thetas and costs; a run without the held-out loop (`--no-eval`) has no per-episode figures.
This evaluates every theta (each file's "before" once, then each run) with the tune's own
objective (`shine_lab.diff`, the file's tree: scenario, objective, lambda, episode length) on
`--episodes` episodes of the tune's eval seed, one batch and one compilation, and writes per
theta the mean objective and its paired difference from "before" (episode by episode, a t
interval), with the run's cost in forward-equivalents. The files must share what defines the
objective and the episodes (scenario, layout, environment, diff.*, planner kind, eval seed).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

LABELS = {"random": "(1+1)-ES", "cma": "CMA-ES"}


def _tree(data: dict):
    """The tune's tree, read as `--config` reads a result file's tree: the file's
    "config_before", or (a file written before its held-out loop) its tuned "config". Either
    serves: every theta is applied over it (shine_lab.diff.apply_theta: the step reads the
    tuned parameters from theta, not from the tree)."""
    import tempfile

    from shine_cli import config

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "tree.json"
        path.write_text(json.dumps({"config": data.get("config_before", data["config"])}))
        return config.resolve_tree(config.bench_base(), files=[path])


def _objective_defining(tree) -> dict:
    """What fixes the objective and the held-out episodes: scenario, layout, environment,
    the objective's settings, the planner kind and the eval seed."""
    from shine_jax import overrides

    d = overrides.to_dict(tree)
    return {"scenario": d["scenario"], "layout": d["layout"], "env": d["env"],
            "diff": d["diff"], "kind": d["planner"]["kind"], "eval_seed": d["tune"]["eval_seed"]}


def paired(objective: np.ndarray, before: np.ndarray) -> dict:
    """Mean objective, and its mean difference from before with a 95 % t interval."""
    from shine_sim.evaluation import stats

    mean, interval = stats.mean_interval(objective - before)
    return {"objective": float(objective.mean()), "difference": mean,
            "interval": list(interval)}


def compare(files: list[Path], *, episodes: int) -> dict:
    import jax.numpy as jnp

    from shine_jax import kinds
    from shine_lab import tune
    from shine_sim.evaluation import bench

    data = [json.loads(Path(f).read_text()) for f in files]
    trees = [_tree(d) for d in data]
    tree = trees[0]
    for f, t in zip(files[1:], trees[1:], strict=True):
        if _objective_defining(t) != _objective_defining(tree):
            raise ValueError(f"{f}: another objective or other episodes than {files[0]}'s")
    params = (bench.make_planner(tree.planner.kind, tree.planner).params
              if tree.planner.kind in kinds.LEARNED else None)
    problem = tune._Problem(tree, params)
    names = tuple(data[0]["params"])
    scenarios, keys = problem.batch(tree.tune.eval_seed, episodes)

    def per_episode(natural: dict) -> np.ndarray:
        theta = {n: jnp.log(jnp.float32(natural[n])) for n in names}
        return np.asarray(problem.f(theta, scenarios, keys)[1].objective, float)

    before = per_episode(data[0]["theta_before"])
    rows = [{"file": str(files[0]), "run": "before", "label": "before", "cost": 0.0,
             "theta": data[0]["theta_before"], **paired(before, before)}]
    for f, d in zip(files, data, strict=True):
        for run, r in d["runs"].items():
            label = f"adam ({d['estimator']})" if run == "adam" else LABELS.get(run, run)
            rows.append({"file": str(f), "run": run, "label": label,
                         "cost": r["cost_forward_equivalents"], "theta": r["theta_after"],
                         **paired(per_episode(r["theta_after"]), before)})
    return {"episodes": episodes, "eval_seed": tree.tune.eval_seed, "params": list(names),
            "scenario": tree.scenario, "time_weight": tree.diff.time_weight,
            "rows": rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.tune_compare",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="+", type=Path, help="tune.json files of one tree")
    p.add_argument("--episodes", type=int, default=64,
                   help="held-out episodes of the tune's eval seed (default 64)")
    p.add_argument("--out", type=Path, required=True, help="the JSON file to write")
    args = p.parse_args(argv)
    from shine_sim.evaluation import metrics

    try:
        if args.episodes < 2:
            raise ValueError("--episodes must be >= 2")
        result = compare(args.files, episodes=args.episodes)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        print(f"tune_compare: {e}", file=sys.stderr)
        return 2
    import jax

    result["device"] = jax.devices()[0].device_kind
    metrics.write_json(result, args.out)
    for r in result["rows"]:
        lo, hi = r["interval"]
        print(f"{r['label']:<22} cost {r['cost']:5.1f}  objective {r['objective']:.4f}  "
              f"minus before {r['difference']:+.4f} [{lo:+.4f}, {hi:+.4f}]  theta {r['theta']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
