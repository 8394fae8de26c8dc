"""CI's wall time on a clean clone: `.ci/run` as CI runs it, timed, its counts kept as data.

    python -m benchmarks.ci_time --out DIR [--repo .] [--data-dir D] [--budget 900]

Clones the repository's HEAD into a fresh temporary directory, runs `CI=true bash .ci/run` there
(the README's install and test command, then the linter) with the ETH/UCY data of --data-dir
(default: $SHINE_DATA) as SHINE_DATA, and writes DIR/ci_time.json: the commit, the wall
time of the whole run and of pytest, the tests passed / failed / skipped, the exit status and
the budget (CI's 15 minutes). Run it alone on the machine: other jobs inflate the time. Exit
status: that of `.ci/run`.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SUMMARY = re.compile(r"=+ (.*?) in ([\d.]+)s")
COUNT = re.compile(r"(\d+) (passed|failed|skipped|deselected|errors?)")


def parse_pytest(log: str) -> dict:
    """{"passed", "failed", "skipped", "deselected", "errors", "pytest_s"} from pytest's last
    summary line in `log` (zeros and None where absent)."""
    out = {"passed": 0, "failed": 0, "skipped": 0, "deselected": 0, "errors": 0,
           "pytest_s": None}
    found = SUMMARY.findall(log)
    if not found:
        found = re.findall(r"^(\d+ (?:passed|failed|errors?)\b.*?) in ([\d.]+)s", log, re.M)
    if found:
        counts, seconds = found[-1]
        out["pytest_s"] = float(seconds)
        for n, what in COUNT.findall(counts):
            out["errors" if what.startswith("error") else what] = int(n)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ci_time",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--repo", type=Path, default=Path("."), help="the repository to clone "
                        "(its HEAD; default: .)")
    parser.add_argument("--data-dir", default=os.environ.get("SHINE_DATA"),
                        help="the ETH/UCY directory the tests read (default: $SHINE_DATA)")
    parser.add_argument("--budget", type=float, default=900.0, help="CI's budget in s")
    args = parser.parse_args(argv)
    repo = args.repo.resolve()
    if not (repo / ".git").exists():
        parser.exit(2, f"{parser.prog}: error: {repo} is not a git checkout\n")
    if not args.data_dir or not Path(args.data_dir).is_dir():
        parser.exit(2, f"{parser.prog}: error: no ETH/UCY data directory (--data-dir or "
                    f"$SHINE_DATA; got {args.data_dir!r})\n")
    commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], check=True,
                            capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
        env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
        env["SHINE_DATA"] = str(Path(args.data_dir).resolve())
        venv = os.environ.get("VIRTUAL_ENV")  # CI has no virtual environment active
        if venv:
            env["PATH"] = os.pathsep.join(d for d in env.get("PATH", "").split(os.pathsep)
                                          if not d.startswith(venv))
        env["CI"] = "true"
        t0 = time.time()
        proc = subprocess.run(["bash", ".ci/run"], cwd=clone, env=env, capture_output=True,
                              text=True)
        wall = time.time() - t0
    log = proc.stderr + proc.stdout  # the tail kept: pytest's summary and the linter's
    result = {"commit": commit, "wall_s": round(wall, 1), **parse_pytest(log),
              "returncode": proc.returncode, "budget_s": args.budget,
              "within_budget": wall <= args.budget, "cpus": os.cpu_count(),
              "date": time.strftime("%Y-%m-%d"), "tail": log[-2000:]}
    from benchmarks.common import write_report

    write_report(args.out, "ci_time.json", result)
    print(f"ci: rc {proc.returncode}, {result['passed']} passed, {result['failed']} failed, "
          f"pytest {result['pytest_s']} s, wall {wall:.0f} s (budget {args.budget:.0f} s)")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
