"""Two `benchmarks.closed_loop` runs (or two `shine bench` runs) of the same seeded episodes
side by side: per planner, each run's throughput and success, and the paired success
difference on the same episodes.

    python -m benchmarks.closed_loop_pair A_DIR B_DIR --out FILE [--labels A,B]
                                          [--planners PA,PB]

A_DIR and B_DIR each hold a closed_loop.json and its episodes.csv (one batch per planner, e.g.
the same tree with one setting changed: `--set run.stage_algebra=scalar`), or each a `shine
bench` output folder (metrics.json and episodes.csv: its first chunk's seconds, compile
included, stand for the first call; no per-period times). Writes FILE (JSON):
for each planner both runs' rows (episodes per minute, ms per control period, the steps the
batch ran, the first call's seconds) and, on the episodes both ran, the counts of episodes both
succeed on, only A, only B and neither, McNemar's exact p, B minus A with Newcombe's paired
interval ("tie" when it holds zero), and the mean time-to-goal difference over the episodes both
finish. --planners PA,PB pairs planner PA of A_DIR with planner PB of B_DIR instead (two planners
of the same seeded episodes run in separate calls, e.g. SHINE against Guidance-MPCC); the entry
is named "PA-vs-PB". A missing or malformed file, runs of other episodes (scenario, seed,
episode count or pedestrians differ), of other devices, or with no episode in common are
one-line errors (exit 2).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from shine_sim.evaluation import stats
from shine_sim.evaluation.reports import json_safe


class PairError(Exception):
    pass


def read_run(folder: Path) -> tuple[dict, dict[str, dict[int, dict]]]:
    """(closed_loop.json or a `shine bench` metrics.json as one, {planner: {episode:
    episodes.csv row}}) of one run."""
    bench = not (folder / "closed_loop.json").exists() and (folder / "metrics.json").exists()
    name = "metrics.json" if bench else "closed_loop.json"
    try:
        meta = json.loads((folder / name).read_text())
        with open(folder / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError as e:
        raise PairError(f"{folder}: no {Path(e.filename).name} (a benchmarks.closed_loop "
                        f"output folder holds closed_loop.json and episodes.csv, a shine bench "
                        f"one metrics.json and episodes.csv)") from None
    except json.JSONDecodeError as e:
        raise PairError(f"{folder}/{name}: not JSON ({e})") from None
    if bench:
        meta = _bench_meta(meta)
    episodes: dict[str, dict[int, dict]] = {}
    for r in rows:
        episodes.setdefault(r["planner"], {})[int(r["episode"])] = r
    return meta, episodes


def _bench_meta(metrics: dict) -> dict:
    """A `shine bench` metrics.json in closed_loop.json's terms."""
    rows = []
    for planner, entry in metrics["planners"].items():
        timing = (metrics.get("timing") or {}).get(planner, {})
        rows.append({"planner": planner, "episodes": entry["n_episodes"],
                     "episodes_per_minute": timing.get("episodes_per_minute"),
                     "ms_per_step": None, "steps_run": None,
                     "first_call_s": timing.get("first_chunk_s"), "run_s": timing.get("rest_s"),
                     "success_rate": entry["success_rate"]})
    run = metrics.get("run") or {}
    return {"config": metrics.get("config"), "device": run.get("device"), "jax": None,
            "date": None, "rows": rows}


def _row(meta: dict, planner: str) -> dict:
    for r in meta["rows"]:
        if r["planner"] == planner:
            return {k: r.get(k) for k in ("episodes", "episodes_per_minute", "ms_per_step",
                                          "steps_run", "first_call_s", "run_s",
                                          "success_rate")}
    raise PairError(f"closed_loop.json has no row for {planner}")


def _renamed(meta: dict, planner: str, entry: str) -> dict:
    """meta with planner's closed-loop row named entry (for a cross pairing)."""
    rows = [dict(r, planner=entry) if r["planner"] == planner else r
            for r in meta.get("rows", [])]
    return dict(meta, rows=rows)


SAME_EPISODES = ("scenario", "seed", "n_peds")  # config keys two paired runs must share


def _check_same_episodes(meta_a: dict, meta_b: dict, a_dir: Path, b_dir: Path) -> None:
    ca, cb = meta_a.get("config") or {}, meta_b.get("config") or {}
    for key in SAME_EPISODES:
        if ca.get(key) != cb.get(key):
            raise PairError(f"{a_dir} and {b_dir} ran other episodes: config {key} "
                            f"{ca.get(key)!r} against {cb.get(key)!r}")
    if meta_a.get("device") != meta_b.get("device"):
        raise PairError(f"{a_dir} ran on {meta_a.get('device')}, {b_dir} on "
                        f"{meta_b.get('device')}: pair runs of one device")


def pair(a_dir: Path, b_dir: Path, labels: tuple[str, str],
         cross: tuple[str, str] | None = None) -> dict:
    meta_a, ep_a = read_run(a_dir)
    meta_b, ep_b = read_run(b_dir)
    _check_same_episodes(meta_a, meta_b, a_dir, b_dir)
    if cross is not None:  # planner cross[0] of A against planner cross[1] of B, as one entry
        for run, eps, name in ((a_dir, ep_a, cross[0]), (b_dir, ep_b, cross[1])):
            if name not in eps:
                raise PairError(f"{run} has no planner {name!r} (it has {', '.join(eps)})")
        entry = f"{cross[0]}-vs-{cross[1]}"
        meta_a, meta_b = _renamed(meta_a, cross[0], entry), _renamed(meta_b, cross[1], entry)
        ep_a, ep_b = {entry: ep_a[cross[0]]}, {entry: ep_b[cross[1]]}
    planners = [p for p in ep_a if p in ep_b]
    if not planners:
        raise PairError(f"{a_dir} and {b_dir} share no planner")
    out = {"labels": list(labels), "runs": [a_dir.name, b_dir.name],
           "device": meta_a.get("device"), "jax": meta_a.get("jax"),
           "date": meta_a.get("date"), "planners": {}}
    for p in planners:
        common = sorted(set(ep_a[p]) & set(ep_b[p]))
        if not common:
            raise PairError(f"{p}: {a_dir} and {b_dir} have no episode in common")
        if len(common) != len(ep_a[p]) or len(common) != len(ep_b[p]):
            raise PairError(f"{p}: {a_dir} has {len(ep_a[p])} episodes, {b_dir} "
                            f"{len(ep_b[p])}: pair runs of the same episodes")
        sa = np.array([ep_a[p][e]["outcome"] == "success" for e in common])
        sb = np.array([ep_b[p][e]["outcome"] == "success" for e in common])
        q = stats.paired_comparison(sb, sa)  # B minus A
        finished = [e for e, x, y in zip(common, sa, sb, strict=True) if x and y]
        dt = np.array([float(ep_b[p][e]["time_to_goal"]) - float(ep_a[p][e]["time_to_goal"])
                       for e in finished])
        same = sum(ep_a[p][e]["outcome"] == ep_b[p][e]["outcome"] for e in common)
        out["planners"][p] = {
            "runs": {labels[0]: _row(meta_a, p), labels[1]: _row(meta_b, p)},
            "episodes": len(common), "same_outcome": int(same),
            "paired": {"both": q["both"], f"only_{labels[0]}": q["only_b"],
                       f"only_{labels[1]}": q["only_a"], "neither": q["neither"],
                       "mcnemar_p": q["mcnemar_p"], "difference": q["difference"],
                       "ci": q["ci"], "tie": q["tie"]},
            "time_to_goal_difference_s": (stats.mean_interval(dt)[0] if dt.size else None)}
    return out


def _rate(row: dict) -> str:
    if row["episodes_per_minute"] is None:  # a shine bench run: its first chunk
        return f"first chunk {row['first_call_s']:.1f} s (compile included)"
    if row.get("ms_per_step") is None:  # a shine bench run of several chunks
        return f"{row['episodes_per_minute']:.0f} episodes/min"
    return (f"{row['episodes_per_minute']:.0f} episodes/min ({row['ms_per_step']:.1f} "
            "ms/period)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.closed_loop_pair",
                                description="Pair two benchmarks.closed_loop runs episode by "
                                            "episode (throughput, paired success).")
    p.add_argument("a", type=Path, help="the first run's folder (closed_loop.json, episodes.csv)")
    p.add_argument("b", type=Path, help="the second run's folder")
    p.add_argument("--out", type=Path, required=True, help="output JSON file")
    p.add_argument("--labels", default="a,b", help="names of the two runs (default: a,b)")
    p.add_argument("--planners", default=None,
                   help="PA,PB: pair planner PA of the first run with PB of the second")
    args = p.parse_args(argv)
    cross = None
    if args.planners is not None:
        cross = tuple(x.strip() for x in args.planners.split(","))
        if len(cross) != 2 or not all(cross):
            print("closed_loop_pair: --planners needs two names, e.g. shine,gmpcc",
                  file=sys.stderr)
            return 2
    labels = tuple(x.strip() for x in args.labels.split(","))
    if len(labels) != 2 or not all(labels) or labels[0] == labels[1]:
        print("closed_loop_pair: --labels needs two distinct names, e.g. matrix,scalar",
              file=sys.stderr)
        return 2
    try:
        result = pair(args.a, args.b, labels, cross)
    except KeyError as e:
        print(f"closed_loop_pair: {args.a} or {args.b}: not a benchmarks.closed_loop run "
              f"(no field {e})", file=sys.stderr)
        return 2
    except PairError as e:
        print(f"closed_loop_pair: {e}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(args.out.suffix + ".tmp")
    tmp.write_text(json.dumps(json_safe(result), indent=1) + "\n")
    tmp.replace(args.out)
    for name, v in result["planners"].items():
        ra, rb = (v["runs"][k] for k in labels)
        q = v["paired"]
        print(f"{name}: {labels[0]} {_rate(ra)}, {labels[1]} {_rate(rb)}; success "
              f"{ra['success_rate']:.4f} / {rb['success_rate']:.4f}, {labels[1]} minus "
              f"{labels[0]} {q['difference']:+.4f} [{q['ci'][0]:+.4f}, {q['ci'][1]:+.4f}] "
              f"(McNemar p = {q['mcnemar_p']:.2g}{', a tie' if q['tie'] else ''})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
