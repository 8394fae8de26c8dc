"""The DRL baseline's seeds in the corridor, and which one ships (issue 38 item 4).

    python -m benchmarks.drl_seeds --dir DIR [--out DIR] [--episodes 1000] [--seed 0]
        [--train [--seeds 0,1,2]] [--no-shipped] [--quick] [--set KEY=VALUE ...]

DIR holds the checkpoints of `shine train-drl --seeds 0,1,2 --out DIR` (DIR/drl_seed{s}.msgpack;
--train trains them first, the same way, in this process). Each checkpoint, and the shipped
weights (shine_jax/weights/drl.msgpack; --no-shipped leaves them out) as one more row, drives the
planner `drl` of `shine bench` (`--set drl.weights=FILE`: the same machinery,
shine_sim.evaluation.bench) in the corridor on the same --episodes seeded episodes (seed
--seed, paired across checkpoints) in two crowds: the reference crowd (`shine bench`'s default)
and the calibrated one (configs/crowd_calibrated.toml: Social Force and walking speed).

Per checkpoint and crowd: success with its Wilson interval, collision, timeout and time to goal
(successful episodes), the paired success against the shipped weights (McNemar's exact test),
and per crowd the spread over the trained seeds (lowest and highest success, whether every two
seeds' intervals overlap).

The ship rule (`ship_rule`) never looks at the corridor, which is the test world: among the
checkpoints (the shipped one included) it picks the one whose final greedy evaluation in its
training run (circle crossing, the training distribution, on the run's own evaluation episodes,
from the checkpoint's meta) has the highest success rate, where a difference inside the two 95 %
Wilson intervals is a tie (the house rule; 100 evaluation episodes resolve about 10 points); ties
go to the lower collision rate (same tie rule), then to the shipped weights (no change without
evidence), then to the best rates and the lower seed. The output says which it picks and whether
that is the shipped one.

Writes OUT/drl_seeds.json (atomically: per row and crowd the figures above, the spread, the
rule's pick, the command, commit, device, date and config tree) and prints a table. --quick: a
CPU smoke (4 episodes of 2 s; with --train the smoke recipe), seconds plus compilation.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
from datetime import date
from pathlib import Path

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report
from shine_sim.evaluation import stats

PROG = "python -m benchmarks.drl_seeds"
CROWDS = ("reference", "calibrated")
SHIPPED = "shipped"
#: The ship rule in words (`ship_rule`), as drl_seeds.json records it.
RULE = ("highest final greedy circle-crossing evaluation success (the training run's own "
        "evaluation episodes), a difference inside the 95 % Wilson intervals being a tie; "
        "ties: lowest collision (same tie rule), then the shipped weights, then the best "
        "rates and the lowest seed; the corridor is never looked at")
RESULT_FILE = "drl_seeds.json"
#: --quick: episodes and control periods per episode (2 s at 20 Hz)
QUICK_EPISODES, QUICK_STEPS = 4, 40
_CHECKPOINT = re.compile(r"drl_seed(\d+)\.msgpack")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 2)[2])
    p.add_argument("--dir", type=Path, required=True, help="the seeds' checkpoints "
                   "(DIR/drl_seed{s}.msgpack, as `shine train-drl --seeds ... --out DIR` writes)")
    p.add_argument("--out", type=Path, help="output directory (default: --dir)")
    p.add_argument("--episodes", type=int, help="corridor episodes per checkpoint and crowd "
                   f"(default 1000; --quick {QUICK_EPISODES})")
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed (default 0)")
    p.add_argument("--chunk", type=int, help="episodes per compiled batch (default: all)")
    p.add_argument("--train", action="store_true", help="train the seeds first "
                   "(shine_train.drl.train_seeds, the tree's drl_train recipe) into --dir")
    p.add_argument("--seeds", default="0,1,2", help="--train: the seeds (default %(default)s)")
    p.add_argument("--no-shipped", action="store_true", help="leave the shipped weights out")
    p.add_argument("--quick", action="store_true", help=f"CPU smoke: {QUICK_EPISODES} episodes "
                   f"of {QUICK_STEPS} control periods; --train: DRLTrainConfig.smoke()")
    add_config_arguments(p)
    args = p.parse_args(argv)
    if args.episodes is None:
        args.episodes = QUICK_EPISODES if args.quick else 1000
    if args.episodes < 1 or (args.chunk is not None and args.chunk < 1):
        p.error("--episodes and --chunk must be >= 1")
    if args.train:
        from shine_cli.train_drl import parse_seeds

        try:
            args.seeds = parse_seeds(args.seeds)
        except ValueError as e:
            p.error(str(e))
    args.out = args.out or args.dir
    return args


# ---------------------------------------------------------------------------------------------
# The ship rule and the table (pure: no jax)


def _tie_aware_best(labels: list[str], rate, n, higher_is_better: bool) -> list[str]:
    """The labels no other label beats on one rate: A beats B when their 95 % Wilson intervals
    (rate x n successes of n) are apart in A's favour; with n None the rates count as exact
    (A beats B when strictly better)."""
    def interval(label):
        return stats.wilson_interval(round(rate(label) * n(label)), n(label))

    def beats(a, b):
        if n(a) is None or n(b) is None:
            return rate(a) > rate(b) if higher_is_better else rate(a) < rate(b)
        (a_lo, a_hi), (b_lo, b_hi) = interval(a), interval(b)
        return a_lo > b_hi if higher_is_better else a_hi < b_lo

    return [b for b in labels if not any(beats(a, b) for a in labels if a != b)]


def ship_rule(candidates: dict[str, dict]) -> str:
    """The checkpoint to ship, by its training run's final greedy evaluation (circle crossing,
    never the corridor), with the house rule that a difference inside its interval is a tie:
    the checkpoints no other beats on success (95 % Wilson intervals apart, on the evaluation's
    n episodes); of those, the ones no other of them beats on collisions; of those, the shipped
    weights (label SHIPPED) if among them: no change without evidence. candidates: {label:
    {"success_rate", "collision_rate", "seed" (int or None), "n" (episodes; None or absent:
    the rates count as exact)}}; without the shipped weights among the tied, the best rates
    decide, then the lowest seed. ValueError when there are none."""
    if not candidates:
        raise ValueError("ship rule: no checkpoint to choose from")
    n = lambda label: candidates[label].get("n")  # noqa: E731
    pool = _tie_aware_best(list(candidates), lambda c: candidates[c]["success_rate"], n, True)
    pool = _tie_aware_best(pool, lambda c: candidates[c]["collision_rate"], n, False)
    if SHIPPED in pool:
        return SHIPPED

    def order(label):
        c = candidates[label]
        seed = c.get("seed")
        return (-c["success_rate"], c["collision_rate"], seed if seed is not None else -1, label)

    return min(pool, key=order)


def checkpoints(directory: Path) -> dict[int, Path]:
    """{seed: path} of DIR/drl_seed{s}.msgpack, by seed."""
    found = {}
    for path in sorted(Path(directory).glob("drl_seed*.msgpack")):
        m = _CHECKPOINT.fullmatch(path.name)
        if m:
            found[int(m.group(1))] = path
    return dict(sorted(found.items()))


def row_figures(summary: dict) -> dict:
    """One checkpoint and crowd from `shine_sim.evaluation.metrics.summarize`."""
    mean, ci = summary["mean"], summary["ci95"]
    return {"n": summary["n_episodes"], "success": mean["success_rate"],
            "success_ci95": list(ci["success_rate"]), "collision": mean["collision_rate"],
            "collision_ci95": list(ci["collision_rate"]), "timeout": mean["timeout_rate"],
            "time_to_goal": mean["time_to_goal"], "time_to_goal_ci95": list(ci["time_to_goal"])}


def spread(rows: dict[str, dict], crowd: str) -> dict:
    """The trained seeds' (not the shipped weights') success in one crowd: lowest, highest,
    their difference and whether every two Wilson intervals overlap."""
    seeds = {label: r["crowds"][crowd] for label, r in rows.items() if label != SHIPPED}
    if not seeds:
        return {"n_seeds": 0, "min": None, "max": None, "range": None, "overlap": None}
    rates = {label: c["success"] for label, c in seeds.items()}
    cis = [c["success_ci95"] for c in seeds.values()]
    lo, hi = min(rates, key=rates.get), max(rates, key=rates.get)
    overlap = all(a[0] <= b[1] and b[0] <= a[1] for a in cis for b in cis)
    return {"n_seeds": len(seeds), "min": rates[lo], "min_at": lo, "max": rates[hi],
            "max_at": hi, "range": rates[hi] - rates[lo], "overlap": overlap}


def decide(rows: dict[str, dict]) -> dict:
    """The ship rule applied to rows' training evaluations: {"rule", "pick", "pick_seed",
    "shipped_is_candidate", "differs_from_shipped"}."""
    candidates = {label: r["training_final"] | {"seed": r["seed"]} for label, r in rows.items()
                  if r.get("training_final")}
    pick = ship_rule(candidates)
    return {"rule": RULE,
            "pick": pick, "pick_seed": rows[pick]["seed"],
            "shipped_is_candidate": SHIPPED in candidates,
            "differs_from_shipped": pick != SHIPPED}


def markdown(doc: dict) -> str:
    """The table printed at the end (and the spread and the pick)."""
    def num(x, ci=None, digits=3):
        if x is None or x != x:  # none, or NaN (no successful episode)
            return "-"
        return f"{x:.{digits}f}" + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else "")

    lines = ["| checkpoint | training eval success / collision | crowd | n | success [95% CI] "
             "| collision | timeout | time to goal s | paired vs shipped |",
             "|---" * 9 + "|"]
    for label, r in doc["rows"].items():
        tf = r.get("training_final") or {}
        train = (f"{tf['success_rate']:.2f} / {tf['collision_rate']:.2f}" if tf else "-")
        for crowd in doc["crowds"]:
            c = r["crowds"][crowd]
            pair = (doc.get("paired") or {}).get(crowd, {}).get(label)
            vs = "-" if pair is None else (f"{pair['only_other']} / {pair['only_' + SHIPPED]}, "
                                           f"p = {pair['mcnemar_p']:.2g}")
            lines.append(f"| {label} | {train} | {crowd} | {c['n']} | "
                         f"{num(c['success'], c['success_ci95'])} | {num(c['collision'])} | "
                         f"{num(c['timeout'])} | {num(c['time_to_goal'], digits=2)} | {vs} |")
    lines.append("")
    for crowd, s in doc["spread"].items():
        if s["n_seeds"]:
            lines.append(f"{crowd} crowd: seeds' success {s['min']:.3f} ({s['min_at']}) to "
                         f"{s['max']:.3f} ({s['max_at']}), range {s['range']:.3f}; intervals "
                         f"{'all overlap' if s['overlap'] else 'do not all overlap'}")
    d = doc["ship"]
    lines.append(f"ship rule ({d['rule']}): {d['pick']}"
                 + (" (the shipped weights)" if not d["differs_from_shipped"]
                    else " (differs from the shipped weights)"))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Running


def crowd_tree(tree, crowd: str):
    """The tree of one crowd: as given ("reference") or with the calibrated preset's file
    (its Social Force and its desired walking speeds) over it."""
    from benchmarks.crowd_realism import preset_tree

    return tree if crowd == "reference" else preset_tree(tree)


def evaluate(tree, weights: dict[str, str | None], *, chunk: int | None = None,
             log=print) -> tuple[dict, dict]:
    """Each checkpoint of weights ({label: path, None: the shipped weights}) as `shine bench`'s
    planner drl on the tree's seeded episodes (the same for every label): ({label: row_figures},
    {label: per-episode metrics})."""
    import jax

    from shine_sim.evaluation import bench, metrics

    scenarios, keys = bench.seeded_episodes(tree)
    n = keys.shape[0]
    figures, per_episode = {}, {}
    for label, path in weights.items():
        planner = bench.make_planner("drl", tree.planner,
                                     drl=dataclasses.replace(tree.drl, weights=path))
        t0 = time.time()
        traj, first_s, rest_s = bench.run_planner(planner, scenarios, tree.env, keys=keys,
                                                  chunk=min(chunk or n, n))
        per_episode[label] = metrics.batch_metrics(traj, tree.env.control_dt, tree.metrics)
        figures[label] = row_figures(metrics.summarize(per_episode[label]))
        figures[label]["seconds"] = round(time.time() - t0, 1)
        log(f"{label}: success {figures[label]['success']:.3f}, collision "
            f"{figures[label]['collision']:.3f} ({figures[label]['seconds']:.0f} s, "
            f"{jax.devices()[0].device_kind})")
    return figures, per_episode


def _training_final(meta: dict) -> dict | None:
    history = meta.get("history") or []
    if not history:
        return None
    last = history[-1]
    final = {k: last.get(k) for k in ("success_rate", "collision_rate", "timeout_rate",
                                      "return", "episode")}
    return final | {"n": (meta.get("drl_train") or {}).get("eval_episodes")}


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax

    from shine_cli.config import shipped_base
    from shine_sim import provenance
    from shine_sim.baselines import drl
    from shine_sim.evaluation import metrics
    from shine_train import drl as drl_train

    base = shipped_base()
    if args.quick:
        base = dataclasses.replace(
            base, drl_train=drl_train.DRLTrainConfig.smoke(),
            env=dataclasses.replace(base.env, timeout_steps=QUICK_STEPS))
    tree = resolve(args, base, values={"episodes": args.episodes, "seed": args.seed,
                                       "scenario": "corridor"})
    t0 = time.time()
    if args.train:
        drl_train.train_seeds(tree.drl, tree.drl_train, args.seeds, out_dir=args.dir,
                              progress=sys.stderr.isatty(),
                              record={"command": f"{PROG} {' '.join(sys.argv[1:])}",
                                      "config": config_dict(tree)})
    found = checkpoints(args.dir)
    if not found and args.no_shipped:
        print(f"{PROG}: error: no drl_seed*.msgpack in {args.dir}", file=sys.stderr)
        return 2
    weights = {f"seed{s}": str(p) for s, p in found.items()}
    if not args.no_shipped:
        weights[SHIPPED] = None
    rows = {}
    for label, path in weights.items():
        meta = drl.load(path or drl.shipped_path())[2]
        seed = (meta.get("drl_train") or {}).get("seed")
        rows[label] = {"checkpoint": path or str(drl.shipped_path()), "seed": seed,
                       "episodes": meta.get("episodes"),
                       "gradient_steps": meta.get("gradient_steps"),
                       "training_final": _training_final(meta), "crowds": {}}
    paired = {}
    for crowd in CROWDS:
        print(f"{PROG}: {crowd} crowd, {len(weights)} checkpoints x {args.episodes} episodes",
              flush=True)
        figures, per_episode = evaluate(crowd_tree(tree, crowd), weights, chunk=args.chunk)
        for label, f in figures.items():
            rows[label]["crowds"][crowd] = f
        if SHIPPED in per_episode and len(per_episode) > 1:
            paired[crowd] = metrics.paired_outcomes(per_episode, SHIPPED)
    calibrated = crowd_tree(tree, "calibrated")
    doc = {"command": f"{PROG} {' '.join(sys.argv[1:] if argv is None else argv)}",
           "commit": provenance.commit(), "device": jax.devices()[0].device_kind,
           "date": date.today().isoformat(), "wall_s": None, "episodes": args.episodes,
           "seed": args.seed, "crowds": list(CROWDS), "rows": rows, "paired": paired,
           "spread": {crowd: spread(rows, crowd) for crowd in CROWDS},
           "ship": decide(rows),
           "calibrated_social_force": config_dict(calibrated.env.social_force),
           "calibrated_walking_speed": config_dict(calibrated.layout.corridor),
           "config": config_dict(tree)}
    doc["wall_s"] = round(time.time() - t0, 1)
    write_report(args.out, RESULT_FILE, doc)
    print(markdown(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
