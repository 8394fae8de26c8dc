"""Tables II/III in the worlds the planner was not built in, with the configuration that ships.

    python -m benchmarks.worlds --out DIR [--episodes 1024] [--worlds corridor,corridor_exact,...]
        [--planners lmpcc,gmpcc,shine] [--parallel 1] [--chunk E] [--set KEY=VALUE ...]

One `shine bench` run per world, each in its own process (--parallel of them at a time; on a GPU
they share the card: XLA's preallocation is turned off), then one table of every world from the
runs' metrics.json files: DIR/WORLD/ (each run's files), DIR/worlds.json and DIR/worlds.md.
Worlds:

- corridor: Table II's corridor with what `shine export` ships (Kalman prediction on the
  tracker model's noisy slots; `shine bench` by default);
- corridor_exact: the same episodes on exact observations (`shine bench --exact`);
- circle_crossing: CrowdNav's circle crossing, 10 ORCA humans, the robot invisible to them;
- groups: the corridor with social groups head-on and crossing;
- replay: ETH/UCY replays (at most the episodes that pass the screen; the data: $SHINE_DATA).

Per world and planner: success and collision rates with Wilson intervals, active and passive
contacts, time to goal (successful episodes; relative to the replaced human's for replays), and
the paired success of SHINE (Guidance-MPCC when SHINE is not run) against each other planner
(McNemar's exact test): a difference inside its interval is a tie. `--set` is passed to every
run (e.g. --set planner.pedestrian_margin=0.05).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

PROG = "python -m benchmarks.worlds"
#: world -> (scenario, extra `shine bench` arguments)
WORLDS = {
    "corridor": ("corridor", []),
    "corridor_exact": ("corridor", ["--exact"]),
    "circle_crossing": ("circle_crossing", []),
    "groups": ("groups", []),
    "replay": ("replay", []),
}
REPLAY_MAX = 558  # episodes that pass the default screen over the five scenes


def bench_command(world: str, *, episodes: int, planners: str, out: Path, chunk: int | None,
                  settings: list[str], seed: int) -> list[str]:
    """The `shine bench` command line of one world."""
    scenario, extra = WORLDS[world]
    n = min(episodes, REPLAY_MAX) if scenario == "replay" else episodes
    cmd = [sys.executable, "-m", "shine_cli", "bench", "--scenario", scenario, "--episodes",
           str(n), "--planners", planners, "--seed", str(seed), "--out", str(out / world),
           "--chunk", str(min(chunk or n, n)), *extra]
    for item in settings:
        cmd += ["--set", item]
    return cmd


def _fmt(x, ci=None, digits=3) -> str:
    if x is None:
        return "-"
    text = f"{x:.{digits}f}"
    if ci and ci[0] is not None:
        text += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return text


def summarize(out: Path, worlds: list[str]) -> dict:
    """{world: {planner: figures}, "paired": {world: ...}} from the runs' metrics.json."""
    table: dict = {"worlds": {}, "paired": {}, "runs": {}}
    for world in worlds:
        path = out / world / "metrics.json"
        if not path.is_file():
            table["worlds"][world] = None
            continue
        result = json.loads(path.read_text())
        rows = {}
        for name, entry in result["planners"].items():
            ci = entry["ci95"]
            rows[name] = {
                "n": entry["n_episodes"],
                "success": entry["success_rate"], "success_ci95": ci.get("success_rate"),
                "collision": entry["collision_rate"], "collision_ci95": ci.get("collision_rate"),
                "active_contacts": (entry.get("contacts") or {}).get("active"),
                "active_contacts_ci95": ci.get("active_contacts"),
                "passive_contacts": (entry.get("contacts") or {}).get("passive"),
                "time_to_goal": entry.get("time_to_goal"),
                "time_to_goal_ci95": ci.get("time_to_goal"),
                "time_vs_human": (entry.get("relative_to_human") or {}).get("time"),
                "path_vs_human": (entry.get("relative_to_human") or {}).get("path_length"),
                # replays: success where the recorded human kept clear of everyone
                "success_human_clear": (entry.get("relative_to_human") or {}).get(
                    "success_human_clear"),
            }
        table["worlds"][world] = rows
        table["paired"][world] = result.get("paired")
        table["runs"][world] = {"device": result["run"]["device"],
                                "timing": result.get("timing"), "config": result["config"]}
    return table


def markdown(table: dict) -> str:
    lines = ["| world | planner | n | success [95% CI] | collisions | active contacts | "
             "passive | time to goal s | time / human's |", "|---" * 9 + "|"]
    for world, rows in table["worlds"].items():
        if rows is None:
            lines.append(f"| {world} | (no result) |" + " |" * 7)
            continue
        for name, r in rows.items():
            lines.append(
                f"| {world} | {name} | {r['n']} | {_fmt(r['success'], r['success_ci95'])} | "
                f"{_fmt(r['collision'])} | {_fmt(r['active_contacts'])} | "
                f"{_fmt(r['passive_contacts'])} | {_fmt(r['time_to_goal'], digits=2)} | "
                f"{_fmt(r['time_vs_human'], digits=2)} |")
    clear = [(world, name, r["success_human_clear"]) for world, rows in table["worlds"].items()
             for name, r in (rows or {}).items() if r.get("success_human_clear")]
    if clear:
        lines += ["", "Replays, success on the episodes whose recorded human kept clear of "
                  "everyone (`python -m benchmarks.replay_floor`):", "",
                  "| world | planner | k / n | success [95% CI] |", "|---|---|---|---|"]
        lines += [f"| {w} | {name} | {c['k']} / {c['n']} | {_fmt(c['rate'], c['ci95'])} |"
                  for w, name, c in clear]
    lines += ["", "Paired success (same episodes; McNemar's exact test) of the run's target "
              "planner (SHINE, else Guidance-MPCC) against each other one:", "",
              "| world | planner | against | both | only the planner | only the other | neither "
              "| p |", "|---|---|---|---|---|---|---|---|"]
    for world, paired in table["paired"].items():
        for other, row in ((paired or {}).get("outcomes") or {}).items():
            target = paired["target"]
            lines.append(f"| {world} | {target} | {other} | {row['both']} | "
                         f"{row['only_' + target]} | {row['only_other']} | {row['neither']} | "
                         f"{row['mcnemar_p']:.3g} |")
    return "\n".join(lines) + "\n"



def run_parallel(commands: dict[str, list[str]], out: Path, *, parallel: int,
                 prog: str = PROG) -> dict[str, dict]:
    """Run the named command lines, at most `parallel` at a time (XLA's preallocation off: they
    share a GPU), each logging to out/NAME.log; returns {name: {"rc", "wall_s"}}."""
    env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false", PYTHONUNBUFFERED="1")
    todo = list(commands)
    running: dict[str, tuple[subprocess.Popen, float]] = {}
    status: dict[str, dict] = {}
    while todo or running:
        while todo and len(running) < parallel:
            name = todo.pop(0)
            with open(out / f"{name}.log", "w") as log:  # the child keeps its own copy
                running[name] = (subprocess.Popen(commands[name], stdout=log,
                                                  stderr=subprocess.STDOUT, env=env),
                                 time.time())
            print(f"{prog}: started {name}: {' '.join(commands[name][1:])}", flush=True)
        time.sleep(1)
        for name, (proc, t0) in list(running.items()):
            if proc.poll() is not None:
                status[name] = {"rc": proc.returncode, "wall_s": round(time.time() - t0, 1)}
                print(f"{prog}: {name} finished rc {proc.returncode} in "
                      f"{status[name]['wall_s']} s", flush=True)
                del running[name]
    return status

def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 2)[2])
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--worlds", default=",".join(WORLDS), help="comma-separated worlds "
                   "(default: all)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per world and planner "
                   f"(replays: at most the {REPLAY_MAX} that pass the screen)")
    p.add_argument("--planners", default="lmpcc,gmpcc,shine", help="comma-separated planners")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, help="episodes per compiled batch (default: all)")
    p.add_argument("--parallel", type=int, default=1, help="worlds run at the same time")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="passed to every run")
    args = p.parse_args(argv)
    worlds = [w.strip() for w in args.worlds.split(",") if w.strip()]
    bad = [w for w in worlds if w not in WORLDS]
    if bad or not worlds:
        p.error(f"unknown world(s) {', '.join(bad) or args.worlds!r}; choose from "
                f"{','.join(WORLDS)}")
    if args.episodes < 1 or args.parallel < 1:
        p.error("--episodes and --parallel must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    commands = {world: bench_command(world, episodes=args.episodes, planners=args.planners,
                                     out=args.out, chunk=args.chunk, settings=args.set,
                                     seed=args.seed) for world in worlds}
    status = run_parallel(commands, args.out, parallel=args.parallel, prog=PROG)
    table = summarize(args.out, worlds)
    table["status"] = status
    from shine_sim.evaluation.metrics import write_json

    write_json(table, args.out / "worlds.json")
    text = markdown(table)
    from shine_jax import atomic

    atomic.write_text(args.out / "worlds.md", text)
    print(text)
    return 0 if all(s["rc"] == 0 for s in status.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
