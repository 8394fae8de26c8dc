"""CI's wall time on a clean clone: `.ci/run` as CI runs it, timed, its counts kept as data.

    python -m benchmarks.ci_time --out DIR [--repo .] [--budget 900]

Clones the repository's HEAD into a fresh temporary directory (beside a `shared` link to the
data directory's shared/ folder, as CI has it), runs `CI=true bash .ci/run` there (the README's
install and test command, then the linter), and writes DIR/ci_time.json: the commit, the wall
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
        found = re.findall(r"^(\d+ passed.*?) in ([\d.]+)s", log, re.M)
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
    parser.add_argument("--shared", type=Path, default=None, help="the shared/ folder CI finds "
                        "beside the clone (default: ../shared of --repo)")
    parser.add_argument("--budget", type=float, default=900.0, help="CI's budget in s")
    args = parser.parse_args(argv)
    repo = args.repo.resolve()
    shared = (args.shared or repo.parent / "shared").resolve()
    if not (repo / ".git").exists():
        parser.exit(2, f"{parser.prog}: error: {repo} is not a git checkout\n")
    if not (shared / "data" / "eth_ucy").is_dir():
        parser.exit(2, f"{parser.prog}: error: no data at {shared}/data/eth_ucy (--shared)\n")
    commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], check=True,
                            capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        os.symlink(shared, Path(tmp) / "shared")
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
        env = {k: v for k, v in os.environ.items() if k not in ("SHINE_DATA", "VIRTUAL_ENV")}
        venv = os.environ.get("VIRTUAL_ENV")  # CI has no virtual environment active
        if venv:
            env["PATH"] = os.pathsep.join(d for d in env.get("PATH", "").split(os.pathsep)
                                          if not d.startswith(venv))
        env["CI"] = "true"
        t0 = time.time()
        proc = subprocess.run(["bash", ".ci/run"], cwd=clone, env=env, capture_output=True,
                              text=True)
        wall = time.time() - t0
    log = proc.stdout + proc.stderr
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
