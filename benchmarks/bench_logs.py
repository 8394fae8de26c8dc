"""Outcome rows read back from the logs of `shine bench` and `python -m benchmarks.worlds`, for
runs whose own files (metrics.json, episodes.csv) were lost, e.g. a GPU call whose tarball did
not come back.

    python -m benchmarks.bench_logs LABEL[,LABEL...]=LOG [...] --out FILE [--device D]

Per LOG, every planner row it printed (a log of several `shine bench` runs takes one label
per run, comma-separated, or one label numbered by run): from a worlds log, its row table
(world, planner, n, success with its Wilson interval, collisions, active and passive contacts,
time to goal) and the `--set` values of the bench command it started; from a `shine bench` log,
each "(ours, n=N)" column of each Table II it printed (success with its interval, collisions)
with the contacts table's active and passive shares. Every row after the first gets its success
minus the first row's with Newcombe's interval for two independent rates (from the printed
Wilson bounds): where the rows are the same seeded episodes, whose outcomes go together, it is
wider than the paired interval their episodes.csv would give (a conservative test); the printed
rates have three decimals. Writes FILE (kind bench_logs) and prints the rows.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

PROG = "python -m benchmarks.bench_logs"
_RATE = re.compile(r"^\s*([0-9.]+)\s*\[\s*([0-9.]+),\s*([0-9.]+)\]\s*$")
_OURS = re.compile(r"^(.*) \(ours, n=(\d+)\)$")


class LogError(ValueError):
    """A log without any planner row."""


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _rate(cell: str) -> tuple[float, list[float]]:
    m = _RATE.match(cell)
    if not m:
        raise LogError(f"not a rate with its interval: {cell!r}")
    return float(m.group(1)), [float(m.group(2)), float(m.group(3))]


def _worlds_rows(lines: list[str]) -> list[dict]:
    sets = {}
    for line in lines:
        if "started" in line and "shine_cli bench" in line:
            world = line.split("started", 1)[1].split(":", 1)[0].strip()
            sets[world] = re.findall(r"--set (\S+)", line)
    rows = []
    for line in lines:
        c = _cells(line) if line.startswith("|") else []
        if len(c) == 9 and c[0] in sets:
            p, ci = _rate(c[3])
            rows.append({"world": c[0], "planner": c[1], "n": int(c[2]), "success": p,
                         "success_ci": ci, "collision": float(c[4]), "active": float(c[5]),
                         "passive": float(c[6]), "time_to_goal_s": float(c[7]),
                         "sets": sets[c[0]]})
    return rows


def _bench_rows(lines: list[str]) -> list[dict]:
    header = next((_cells(x) for x in lines if x.startswith("| metric |")), None)
    if header is None:
        return []
    table = {}
    for line in lines:
        c = _cells(line) if line.startswith("|") else []
        if c and c[0] in ("success rate (up)", "collision rate (down)"):
            table.setdefault(c[0], c)
    contacts = {}
    for line in lines:
        c = _cells(line) if line.startswith("|") else []
        if len(c) == 3 and _OURS.match(c[0]) and _RATE.match(c[1]) and _RATE.match(c[2]):
            contacts.setdefault(c[0], (_rate(c[1])[0], _rate(c[2])[0]))
    world = next((m.group(1) for x in lines
                  if (m := re.match(r"^Table II: (\S+) scenario", x))), None)
    rows = []
    for j, name in enumerate(header):
        m = _OURS.match(name)
        if not m or "success rate (up)" not in table:
            continue
        p, ci = _rate(table["success rate (up)"][j])
        active, passive = contacts.get(name, (None, None))
        rows.append({"world": world, "planner": m.group(1), "n": int(m.group(2)),
                     "success": p, "success_ci": ci,
                     "collision": _rate(table["collision rate (down)"][j])[0],
                     "active": active, "passive": passive, "time_to_goal_s": None,
                     "sets": []})
    return rows


def read_log(path) -> list[dict]:
    """The planner rows of one worlds or `shine bench` log (LogError when there are none)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    starts = [i for i, x in enumerate(lines) if x.startswith("Table II:")] + [len(lines)]
    rows = _worlds_rows(lines) or [{**r, "run": k + 1} for k, (a, b) in enumerate(
        zip(starts, starts[1:], strict=False)) for r in _bench_rows(lines[a:b])]
    if not rows:
        raise LogError(f"{path}: no planner row (neither a benchmarks.worlds nor a shine bench "
                       "log)")
    return rows


def difference_interval(p1: float, ci1, p2: float, ci2) -> list[float]:
    """Newcombe's interval for p1 - p2 of two independent rates from their Wilson bounds."""
    d = p1 - p2
    return [d - math.hypot(p1 - ci1[0], ci2[1] - p2), d + math.hypot(ci1[1] - p1, p2 - ci2[0])]


def summarize(labelled: list[tuple[str, str]], *, device: str | None = None) -> dict:
    rows = []
    for label, log in labelled:
        found = read_log(log)
        runs = sorted({r.get("run", 1) for r in found})
        names = label.split(",")
        if len(names) not in (1, len(runs)):
            raise LogError(f"{log}: {len(runs)} runs, {len(names)} labels ({label!r})")
        for r in found:
            k = r.pop("run", 1)
            name = (names[runs.index(k)] if len(names) > 1
                    else f"{label} #{k}" if len(runs) > 1 else label)
            rows.append({"label": name, "log": Path(log).name, **r})
    first = rows[0]
    for r in rows[1:]:
        ci = difference_interval(r["success"], r["success_ci"], first["success"],
                                 first["success_ci"])
        r["minus_first"] = {"difference": r["success"] - first["success"], "ci": ci,
                            "excludes_zero": ci[0] > 0 or ci[1] < 0}
    return {"kind": "bench_logs", "device": device, "rows": rows,
            "note": "rates as the logs printed them (three decimals); differences unpaired"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="+", metavar="LABEL=LOG",
                   help="a row label (one per run in the log, comma-separated) and its log")
    p.add_argument("--out", required=True, metavar="FILE", help="the JSON to write")
    p.add_argument("--device", help="the machine the logs' runs ran on (recorded)")
    args = p.parse_args(argv)
    from shine_sim.evaluation.reports import write_json

    try:
        labelled = []
        for item in args.logs:
            label, sep, log = item.partition("=")
            if not sep or not label or not log:
                raise LogError(f"expected LABEL=LOG, got {item!r}")
            labelled.append((label, log))
        data = summarize(labelled, device=args.device)
    except LogError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    write_json(data, args.out)
    for r in data["rows"]:
        diff = r.get("minus_first")
        extra = (f"  minus first {diff['difference']:+.3f} [{diff['ci'][0]:+.3f}, "
                 f"{diff['ci'][1]:+.3f}]" if diff else "")
        print(f"{r['label']}: {r['world']} {r['planner']} n={r['n']} success {r['success']:.3f} "
              f"{r['success_ci']}{extra}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
