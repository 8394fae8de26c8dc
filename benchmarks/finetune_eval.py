"""The fine-tuned SHINE against the shipped one and the baselines, paired on the same episodes.

    python -m benchmarks.finetune_eval DIR [--out FILE] [--headroom FILE]

DIR holds `shine bench` runs of one scenario, seed and episode count (each run's
episodes.csv and metrics.json), as benchmarks/gpu_session.sh's finetune part writes them:

- DIR/eval_shipped: Guidance-MPCC (J_len) and the shipped SHINE;
- DIR/eval_h0_rule: Guidance-MPCC with the H = 0 rule as its selector (planner.heuristic);
- DIR/eval_finetuned: SHINE with `shine finetune`'s weights (--weights).

Per variant: success and collision rates (Wilson intervals), time to goal and jerk over
successful episodes (t intervals), the share of encounters passed behind the pedestrian
(clustered by episode); then each variant's paired success against Guidance-MPCC and against
the shipped SHINE (the difference with Newcombe's interval, McNemar's exact p: a tie at
p >= 0.05); DIR/finetune.json (`shine finetune`'s record), where present, is
kept inside. With --headroom (a `shine branches --oracle` branches.json of the
same scenario), the share of the oracle's measured headroom that the fine-tune recovers
(different episodes: the ratio of two differences, stated as such). Writes DIR/finetune_eval.json
(default; every run's config tree inside) and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from shine_sim.evaluation import stats

PROG = "python -m benchmarks.finetune_eval"
#: variant -> (run folder, planner in its episodes.csv)
VARIANTS = {
    "gmpcc": ("eval_shipped", "gmpcc"),
    "h0_rule": ("eval_h0_rule", "gmpcc"),
    "shine": ("eval_shipped", "shine"),
    "shine_finetuned": ("eval_finetuned", "shine"),
}
LABELS = {"gmpcc": "Guidance-MPCC (J_len)", "h0_rule": "Guidance-MPCC, H = 0 rule",
          "shine": "SHINE (shipped imitation weights)",
          "shine_finetuned": "SHINE fine-tuned on closed-loop outcomes"}


def read_run(folder: Path) -> tuple[dict, dict[str, dict[str, np.ndarray]]]:
    """(metrics.json, {planner: {column: (E,) array}}) of one `shine bench` run, by episode."""
    meta = json.loads((folder / "metrics.json").read_text())
    rows: dict[str, list[dict]] = {}
    with open(folder / "episodes.csv", newline="") as f:
        for row in csv.DictReader(f):
            rows.setdefault(row["planner"], []).append(row)
    out = {}
    for planner, items in rows.items():
        items.sort(key=lambda r: int(r["episode"]))
        cols = {k: np.array([r[k] for r in items]) for k in items[0]}
        out[planner] = {
            "episode": cols["episode"].astype(int),
            "success": cols["outcome"] == "success",
            "collision": cols["outcome"] == "collision",
            "time_to_goal": cols["time_to_goal"].astype(float),
            "avg_jerk": cols["avg_jerk"].astype(float),
            "n_encounters": cols["n_encounters"].astype(float),
            "n_after": cols["n_after"].astype(float)}
    return meta, out


def _rate(k: int, n: int) -> dict:
    lo, hi = stats.wilson_interval(k, n)
    return {"k": k, "n": n, "rate": k / n if n else float("nan"), "ci": [lo, hi]}


def _mean(x: np.ndarray) -> dict:
    m, (lo, hi) = stats.mean_interval(x)
    return {"mean": m, "ci": [lo, hi], "n": int(x.size)}


def _paired(a: np.ndarray, b: np.ndarray) -> dict:
    pair = stats.paired_comparison(a, b)
    return {"difference": pair["difference"], "ci": pair["ci"], "only_a": pair["only_a"],
            "only_b": pair["only_b"], "mcnemar_p": pair["mcnemar_p"],
            "tie": pair["mcnemar_p"] >= 0.05}


def evaluate(folder: Path, headroom: dict | None = None) -> dict:
    """The paired table of the variants found in folder (see the module docstring)."""
    runs, per, trees, runs_meta, keys = {}, {}, {}, {}, None
    for name, (sub, planner) in VARIANTS.items():
        if not (folder / sub / "episodes.csv").exists():
            continue
        if sub not in runs:
            runs[sub] = read_run(folder / sub)
        meta, by_planner = runs[sub]
        if planner not in by_planner:
            continue
        cfg = meta["config"]
        key = (cfg["scenario"], cfg["seed"], cfg["episodes"])
        if keys is None:
            keys = key
        elif key != keys:
            raise ValueError(f"{sub}: scenario/seed/episodes {key} differ from {keys}: "
                             "not the same episodes")
        per[name], trees[name] = by_planner[planner], cfg
        runs_meta[name] = {"run": sub, **{k: meta["run"].get(k) for k in
                                          ("commit", "device", "weights")},
                           "timing": meta.get("timing", {}).get(planner)}
    if "gmpcc" not in per:
        raise ValueError(f"{folder}: no Guidance-MPCC run (eval_shipped/episodes.csv)")
    table: dict = {"scenario": keys[0], "seed": keys[1], "episodes": keys[2], "variants": {},
                   "paired_vs_gmpcc": {}, "runs": runs_meta, "configs": trees,
                   "device": runs_meta["gmpcc"]["device"]}
    for name, ep in per.items():
        ok = ep["success"]
        table["variants"][name] = {
            "label": LABELS[name],
            "success": _rate(int(ok.sum()), ok.size),
            "collision": _rate(int(ep["collision"].sum()), ok.size),
            "time_to_goal": _mean(ep["time_to_goal"][ok]),
            "jerk": _mean(ep["avg_jerk"][ok]),
            "passes_behind": dict(zip(("share", "ci"), stats.ratio_interval(
                ep["n_after"], ep["n_encounters"]), strict=True)),
        }
        if name != "gmpcc":
            table["paired_vs_gmpcc"][name] = _paired(ok, per["gmpcc"]["success"])
        if name != "shine" and "shine" in per:
            table.setdefault("paired_vs_shine", {})[name] = _paired(ok, per["shine"]["success"])
    if (folder / "finetune.json").exists():  # the fine-tune's own record (rounds, losses, tree)
        record = json.loads((folder / "finetune.json").read_text())
        table["finetune"] = {"report": record.get("report"), "config": record.get("config")}
    if "shine" in per and "shine_finetuned" in per:
        pair = table["paired_vs_shine"]["shine_finetuned"]  # the headline pair, by its name
        table["finetuned_vs_shipped"] = pair
        if headroom is not None:
            h = headroom["headroom"]
            gap = float(h["difference"])
            table["headroom"] = {"oracle_minus_planner": gap, "ci": h["ci95"],
                                 "episodes": h.get("episodes_done"),
                                 "recovered_share": pair["difference"] / gap if gap > 0
                                 else None}
    return table


def markdown(table: dict) -> str:
    lines = [f"{table['scenario']}, seed {table['seed']}, {table['episodes']} episodes "
             "(the same episodes for every variant)", "",
             "| variant | success [95% CI] | collisions | time to goal s | jerk | passes behind "
             "| paired vs Guidance-MPCC (McNemar p) |", "|---|---|---|---|---|---|---|"]
    for name, v in table["variants"].items():
        s, c, t, j, b = (v["success"], v["collision"], v["time_to_goal"], v["jerk"],
                         v["passes_behind"])
        pair = table["paired_vs_gmpcc"].get(name)
        paired = "-" if pair is None else (
            f"{pair['difference']:+.3f} [{pair['ci'][0]:+.3f}, {pair['ci'][1]:+.3f}] "
            f"(p = {pair['mcnemar_p']:.2g}{', tie' if pair['tie'] else ''})")
        lines.append(f"| {v['label']} | {s['rate']:.3f} [{s['ci'][0]:.3f}, {s['ci'][1]:.3f}] "
                     f"| {c['rate']:.3f} | {t['mean']:.2f} | {j['mean']:.2f} "
                     f"| {b['share']:.3f} | {paired} |")
    lines.append("")
    for name, pair in (table.get("paired_vs_shine") or {}).items():
        lines.append(f"{table['variants'][name]['label']} minus the shipped SHINE: "
                     f"{pair['difference']:+.3f} [{pair['ci'][0]:+.3f}, {pair['ci'][1]:+.3f}], "
                     f"McNemar p = {pair['mcnemar_p']:.2g}{' (a tie)' if pair['tie'] else ''}.")
    h = table.get("headroom")
    if h and h["recovered_share"] is not None:
        lines.append(f"Share of the oracle's headroom ({h['oracle_minus_planner']:+.3f}, "
                     f"{h['episodes']} other episodes) recovered: {h['recovered_share']:.2f}.")
    return "\n".join(lines) + "\n"


def write_json(data: dict, path: Path) -> None:
    """Write data to path atomically (a temporary file in the same folder, then a rename)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("dir", type=Path, help="the folder with eval_shipped/, eval_h0_rule/, "
                    "eval_finetuned/")
    ap.add_argument("--out", type=Path, help="output JSON (default: DIR/finetune_eval.json)")
    ap.add_argument("--headroom", type=Path, help="a `shine branches --oracle` branches.json "
                    "of the same scenario")
    args = ap.parse_args(argv)
    try:
        headroom = json.loads(args.headroom.read_text()) if args.headroom else None
        table = evaluate(args.dir, headroom)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    write_json(table, args.out or args.dir / "finetune_eval.json")
    print(markdown(table), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
