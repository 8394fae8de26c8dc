"""Classes found in the training-data candidate sets against the guidance sample budget.

    python -m benchmarks.training_classes --out DIR [--samples 128 256 512 1000] [--per-scene 2000]

For each ETH/UCY scene (a random subset of its full-window problems) and each sample budget of the
training preset: the share of problems with more than one class, the mean number of classes, how
often the human's own class is among the candidates, the heuristic accuracies (J_len, J_acc,
J_mix; Table I's baselines, paper: 0.772 / 0.605 / 0.759 on average) and the seconds per problem.
This is the measurement behind the training preset's sample budget. Writes DIR/training_classes.json
after every setting, so a cut-off run keeps what it measured.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.training_classes", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--samples", type=int, nargs="+", default=[128, 256, 512, 1000])
    p.add_argument("--scenes", nargs="+", default=["eth", "hotel", "univ", "zara1", "zara2"])
    p.add_argument("--per-scene", type=int, default=2000, help="problems per scene")
    p.add_argument("--chunk", type=int, default=1024)
    p.add_argument("--data-dir", default=None)
    add_config_arguments(p)
    args = p.parse_args(argv)
    from shine_cli.config import offline_base

    tree = resolve(args, offline_base())  # recorded; --samples sweeps the training preset

    import jax
    import numpy as np

    from shine_train import candidates as cand
    from shine_train import eth_ucy, fit

    report = {"device": jax.devices()[0].device_kind, "config": config_dict(tree), "rows": []}
    problems = {s: fit.load_problems(eth_ucy.leave_one_out(s).test, args.data_dir, args.per_scene)
                for s in args.scenes}
    for n_samples in args.samples:
        config = cand.training_config(n_samples=n_samples)
        for scene, probs in problems.items():
            cand.generate(jax.random.PRNGKey(1), probs.take(np.arange(min(8, len(probs)))), config,
                          chunk=args.chunk)  # compile the small shapes outside the timing
            t0 = time.time()
            c = cand.generate(jax.random.PRNGKey(0), probs, config, chunk=args.chunk)
            seconds = time.time() - t0
            n_classes = c.valid.sum(-1)
            best = np.min(np.where(c.valid, c.labels, np.inf), -1)
            row = {"scene": scene, "samples": n_samples, "problems": len(probs),
                   "multi_class": float(np.mean(n_classes > 1)),
                   "mean_classes": float(np.mean(n_classes)),
                   "human_class_found": float(np.mean(best[n_classes > 0] == 0)),
                   "ms_per_problem_incl_compile": round(1e3 * seconds / len(probs), 3)}
            for name, cost in (("J_len", c.length), ("J_acc", c.acceleration),
                               ("J_mix", c.length + c.acceleration)):
                correct, counted = fit.accuracy(cost, c.labels, c.valid)
                row[name] = float(correct[counted].mean()) if counted.any() else float("nan")
            print(row, flush=True)
            report["rows"].append(row)
            write_report(args.out, "training_classes.json", report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
