"""Render BENCHMARKS.md from the results store (results/index.toml and the files it names).

    python -m benchmarks.report            # write BENCHMARKS.md
    python -m benchmarks.report --check    # exit 1 (one line) when BENCHMARKS.md is stale
    python -m benchmarks.report --stdout   # print the page instead of writing it

The manifest, results/index.toml, has three kinds of table (TOML arrays of tables):

- `[[topic]]`: `id`, `title`, optional `note` (one paragraph printed under the heading). Topics
  are rendered in manifest order, one section and one table each.
- `[[result]]`: one result file. `id` (row anchors are `<id>-<row>`), `topic`, `title`, `file`
  (relative to results/), `kind` (the renderer: a key of RENDERERS), `command` (the exact command
  line that wrote the file), `commit` (the code's commit, or "unrecorded"), optional
  `committed_in` (the commit that added the file, when the run's own is unrecorded), `device`,
  `date` (YYYY-MM-DD). All results of a topic have one kind; their rows share the table, in
  manifest order, each row citing its source file by number.
- `[[unkept]]`: a topic whose latest figures exist only as prose in the history page:
  `heading` (a heading of docs/history/benchmarks-2026-12.md, verbatim) and `what` (one line).

Reference values (the paper's Tables I-III) come from the code that prints them beside our runs:
`shine_sim.evaluation.reports.PAPER_TABLE2` / `PAPER_TABLE3` and `shine_train.evaluate.PAPER`. A
value of ours is a tie with the reference when the reference lies inside our 95 % interval; two
planners are a tie when their paired (McNemar) p is at least 0.05, or, for selectors whose rates are
stored without pairs, when the Wilson intervals overlap.

The output is a pure function of the manifest and the files (no clock, sorted where the input
has no order), so `--check` can compare. Errors (missing file, unknown kind or key) are one line
on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
MANIFEST = RESULTS / "index.toml"
PAGE = ROOT / "BENCHMARKS.md"
HISTORY = "docs/history/benchmarks-2026-12.md"
MAX_BYTES = 256_000  # result files are headline JSON, not episode dumps
PROG = "python -m benchmarks.report"

TOPIC_KEYS = {"id", "title", "note"}
RESULT_KEYS = {"id", "topic", "title", "file", "kind", "command", "commit", "committed_in",
               "device", "date"}
RESULT_REQUIRED = RESULT_KEYS - {"committed_in"}
UNKEPT_KEYS = {"heading", "what"}


class ReportError(Exception):
    """A one-line reason the page cannot be rendered."""


# ---------------------------------------------------------------------------------------------
# Formatting


def fmt(x, digits: int = 3) -> str:
    """A number with `digits` decimals; None -> '-'."""
    if x is None:
        return "-"
    return f"{x:.{digits}f}"


def interval(ci, digits: int = 3) -> str:
    """'[lo, hi]'; '' when there is none."""
    if not ci or ci[0] is None or ci[1] is None:
        return ""
    return f"[{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def with_ci(x, ci, digits: int = 3) -> str:
    """'0.960 [0.865, 0.989]' (the value alone where no interval is stored)."""
    text = fmt(x, digits)
    iv = interval(ci, digits)
    return f"{text} {iv}" if iv and x is not None else text


def against(ref, ci, digits: int = 3) -> str:
    """The reference's value beside ours: 'tie' when it lies inside our interval, else which
    side ours is on; the bare value where we have no interval; '-' where there is no reference."""
    if ref is None:
        return "-"
    text = f"{ref:.{digits}f}"
    if not ci or ci[0] is None or ci[1] is None:
        return text
    lo, hi = ci
    if lo <= ref <= hi:
        return f"{text}: tie"
    return f"{text}: ours {'higher' if lo > ref else 'lower'}"


def paired(row: dict | None, target: str = "SHINE") -> str:
    """McNemar's paired success of the target against one planner: a tie at p >= 0.05."""
    if not row:
        return "-"
    mine, other, p = row["only_mine"], row["only_other"], row["mcnemar_p"]
    if p >= 0.05:
        verdict = "tie"
    else:
        verdict = f"{target} {'more' if mine > other else 'fewer'} successes"
    return f"{verdict} ({mine} / {other}, p = {p:.2g})"


def si(x) -> str:
    """A count with three significant digits and a k / M / G suffix; None -> '-'."""
    if x is None:
        return "-"
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}"
    return f"{x:.3g}"


def overlap(a, b) -> bool:
    return bool(a and b) and a[0] <= b[1] and b[0] <= a[1]


def anchor(*parts: str) -> str:
    """An HTML id from parts: lower case, [a-z0-9-] only."""
    text = "-".join(parts).lower()
    return re.sub(r"[^a-z0-9]+", "-", text).strip("-")


def gfm_slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading (first occurrence)."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    return lines


# ---------------------------------------------------------------------------------------------
# Reference values (lazy: the modules import jax)


@functools.cache
def reference() -> dict:
    from shine_sim.evaluation.reports import PAPER_TABLE2, PAPER_TABLE3, PLANNER_LABELS
    from shine_train.evaluate import PAPER

    return {"table2": PAPER_TABLE2, "table3": PAPER_TABLE3, "labels": PLANNER_LABELS,
            "table1": PAPER}


# ---------------------------------------------------------------------------------------------
# Renderers: (data, entry) -> (header, rows, recorded device or None). Rows are lists of cells;
# the first cell of each row is the row's key (made into an anchor by the page).

Rendered = tuple[list[str], list[list[str]], str | None]

CLOSED_LOOP_HEADER = ["world", "observations", "planner", "n", "success [95% CI]",
                      "reference success", "collisions [95% CI]", "reference collisions",
                      "active contacts", "passes behind [95% CI]", "reference passes behind",
                      "paired success against SHINE"]


def _closed_loop_rows(key: str, scenario: str, perception: str, planners: dict,
                      paired_block: dict | None) -> list[list[str]]:
    """Rows of one world: planners {name: {n, success, success_ci, collision, collision_ci,
    active, behind, behind_ci}}; reference values only in the corridor (the paper's world)."""
    ref = reference()
    outcomes = (paired_block or {}).get("outcomes") or {}
    target = (paired_block or {}).get("target", "shine")
    rows = []
    for name in planners:
        p = planners[name]
        label = ref["labels"].get(name, name)
        t2 = ref["table2"].get(label, {}) if scenario == "corridor" else {}
        t3 = ref["table3"].get(label, {}) if scenario == "corridor" else {}
        pair = outcomes.get(name)
        pair = None if pair is None else {"only_mine": pair["only_" + target],
                                          "only_other": pair["only_other"],
                                          "mcnemar_p": pair["mcnemar_p"]}
        obs = "exact" if perception == "exact" else f"{perception} (shipped)"
        rows.append([
            anchor(key, name), scenario, obs, name, str(p["n"]),
            with_ci(p["success"], p["success_ci"], 2),
            against(t2.get("success_rate"), p["success_ci"], 2),
            with_ci(p["collision"], p["collision_ci"], 2),
            against(t2.get("collision_rate"), p["collision_ci"], 2),
            fmt(p["active"], 2), with_ci(p["behind"], p["behind_ci"], 3),
            against(t3.get("after"), p["behind_ci"], 3),
            "-" if name == target else paired(pair),
        ])
    return rows


def render_metrics(data: dict, entry: dict) -> Rendered:
    """`shine bench` metrics.json: one row per planner."""
    config, ci = data["config"], None
    planners = {}
    for name, e in data["planners"].items():
        ci = e["ci95"]
        planners[name] = {
            "n": e["n_episodes"], "success": e["success_rate"], "success_ci": ci["success_rate"],
            "collision": e["collision_rate"], "collision_ci": ci["collision_rate"],
            "active": (e.get("contacts") or {}).get("active"),
            "behind": (e.get("passing") or {}).get("after"), "behind_ci": ci.get("passing_after"),
        }
    rows = _closed_loop_rows(entry["id"], config["scenario"], config["env"]["perception"],
                             planners, data.get("paired"))
    return CLOSED_LOOP_HEADER, rows, data["run"].get("device")


def render_worlds(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.worlds` worlds.json: one row per world and planner (sorted by the
    file's world order)."""
    rows, devices = [], set()
    for world, table_rows in data["worlds"].items():
        if table_rows is None:
            raise ReportError(f"{entry['file']}: world {world!r} has no result")
        run = data["runs"][world]
        devices.add(run["device"])
        planners = {name: {"n": r["n"], "success": r["success"], "success_ci": r["success_ci95"],
                           "collision": r["collision"], "collision_ci": r["collision_ci95"],
                           "active": r["active_contacts"], "behind": None, "behind_ci": None}
                    for name, r in table_rows.items()}
        rows += _closed_loop_rows(f"{entry['id']}-{world}", run["config"]["scenario"],
                                  run["config"]["env"]["perception"], planners,
                                  data["paired"].get(world))
    return CLOSED_LOOP_HEADER, rows, ", ".join(sorted(devices)) or None


TABLE1_COSTS = ("J_len", "J_acc", "J_mix", "J_theta", "H0_rule", "fewest_flips")


def render_table1(data: dict, entry: dict) -> Rendered:
    """`shine evaluate-prediction` table1.json: per scene (then pooled) and cost, the accuracy
    with its Wilson interval, the paper's value, and J_theta's paired difference to the cost."""
    paper = reference()["table1"]
    scenes = [s for s in data if isinstance(data[s], dict) and "selectors" in data[s]
              and s != "avg"]
    header = ["scene", "candidates", "cost", "n", "accuracy [95% Wilson]", "reference",
              "J_theta minus this cost, paired [95% CI]"]
    rows = []
    for scene in [*scenes, "avg"]:
        block = data[scene]["selectors"]["all"]
        label = "pooled" if scene == "avg" else scene
        for cost in TABLE1_COSTS:
            acc = block["accuracy"][cost]
            # the paper's mean is over its five scenes: beside a pooled row only when all are here
            ref = (paper.get(scene, {}).get(cost)
                   if scene != "avg" or len(scenes) == 5 else None)
            pair = block["paired"].get(cost)
            verdict = {"tie": "tie", "J_theta": "J_theta better"}.get(pair and pair["verdict"],
                                                                     f"{cost} better")
            diff = "-" if pair is None else (
                f"{pair['difference']:+.3f} {interval(pair['interval'])} {verdict}")
            rows.append([anchor(entry["id"], label, cost), label, data["candidates"], cost,
                         str(acc["n"]), with_ci(acc["rate"], acc["ci"]),
                         against(ref, acc["ci"]), diff])
    return header, rows, None


def render_branches(data: dict, entry: dict) -> Rendered:
    """`shine branches` branches.json: the decisions, then each selector's oracle hits (all
    decisions with two or more classes, and those that matter) against the planner as run."""
    t, run = data["table"], data["run"]
    planner = run["planner"]
    header = ["quantity", "scenario", "k / n", "rate [95% Wilson]",
              f"against {planner} as run"]
    scenario = data["config"]["scenario"]

    def row(key, label, cell, versus="-"):
        return [anchor(entry["id"], key), label, scenario, f"{cell['k']} / {cell['n']}",
                with_ci(cell["rate"], cell["ci95"]), versus]

    rows = [row("two-classes", "decisions with 2 or more classes (of all decisions)",
                t["with_2_or_more_classes"]),
            row("matter", "decisions that matter (of those with 2 or more classes)",
                t["matter"])]
    for key in sorted(t["branch_collisions"]):
        rows.append(row(f"collisions-{key}", f"branch collisions, {key.replace('_', ' ')}",
                        t["branch_collisions"][key]))
    if "realized" in t:  # files from before the realized classes have none
        rows.append(row("realized-decisions", "decisions whose branches drove two or more ways "
                        "past the crowd (of those with 2 or more classes)",
                        t["realized"]["decisions_with_2_or_more_realized"]))
        rows.append(row("realized-forced", "forced branches that drove another way than the "
                        "chosen one", t["realized"]["forced_branches_realized"]))
    mine = t["selectors"][planner]
    for name in sorted(t["selectors"]):
        for subset, what in (("all", "all decisions with 2 or more classes"),
                             ("matter", "decisions that matter")):
            cell = t["selectors"][name][subset]
            if name == planner or cell["rate"] is None or mine[subset]["rate"] is None:
                versus = "-"  # the planner itself, or no decision in this subset
            else:
                versus = ("tie" if overlap(cell["ci95"], mine[subset]["ci95"]) else
                          ("higher" if cell["rate"] > mine[subset]["rate"] else "lower"))
            rows.append(row(f"{name}-{subset}", f"{name} picks the oracle, {what}", cell, versus))
    return header, rows, run.get("device")


def render_headroom(data: dict, entry: dict) -> Rendered:
    """`shine branches --oracle` branches.json: the oracle planner against the planner as run on
    the same episodes (paired: the difference with Newcombe's interval, McNemar's exact p), the
    oracle's collisions and how often its replans forced another class than the planner's."""
    h, run = data["headroom"], data["run"]
    planner, scenario = run["planner"], data["config"]["scenario"]
    header = ["quantity", "scenario", "k / n", "rate [95% CI]", "paired"]
    done = h["episodes_done"]
    verdict = ("tie" if h["mcnemar_p"] >= 0.05 else
               "oracle better" if h["difference"] > 0 else f"{planner} better")
    versus = (f"{verdict} ({h['only_oracle']} only the oracle / {h['only_' + planner]} only "
              f"{planner}, McNemar p = {h['mcnemar_p']:.2g})")

    def cell(c):
        return f"{c['k']} / {c['n']}", with_ci(c["rate"], c["ci95"])

    rows = [[anchor(entry["id"], "oracle"), "oracle planner success", scenario,
             *cell(h["oracle"]), "-"],
            [anchor(entry["id"], planner), f"{planner} success", scenario, *cell(h[planner]),
             "-"],
            [anchor(entry["id"], "headroom"), f"headroom: oracle minus {planner} ({done} "
             "paired episodes)", scenario, "-", with_ci(h["difference"], h["ci95"]), versus],
            [anchor(entry["id"], "oracle-collisions"), "oracle planner collisions", scenario,
             *cell(h["oracle_collisions"]), "-"],
            [anchor(entry["id"], "oracle-switched"), "oracle replans that forced another class "
             f"than {planner}'s", scenario, f"of {h['oracle_replans']}",
             fmt(h["oracle_switched"]), "-"]]
    return header, rows, run.get("device")


def render_finetune_eval(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.finetune_eval` finetune_eval.json: each variant's success on the
    same episodes with its paired difference to Guidance-MPCC, then the fine-tuned SHINE
    against the shipped one (a tie at McNemar p >= 0.05)."""
    header = ["variant", "scenario, episodes", "success [95% CI]", "collisions",
              "time to goal s", "passes behind", "paired against Guidance-MPCC"]
    where = f"{data['scenario']}, seed {data['seed']}, {data['episodes']}"

    def versus(pair):
        if pair is None:
            return "-"
        verdict = "tie" if pair["tie"] else ("higher" if pair["difference"] > 0 else "lower")
        return (f"{with_ci(pair['difference'], pair['ci'])}: {verdict} "
                f"(p = {pair['mcnemar_p']:.2g})")

    rows = []
    for name, v in data["variants"].items():
        rows.append([anchor(entry["id"], name), v["label"], where,
                     with_ci(v["success"]["rate"], v["success"]["ci"]),
                     fmt(v["collision"]["rate"]), fmt(v["time_to_goal"]["mean"], 2),
                     fmt(v["passes_behind"]["share"]), versus(data["paired_vs_gmpcc"].get(name))])
    pair = data.get("finetuned_vs_shipped")
    if pair:
        rows.append([anchor(entry["id"], "finetuned-vs-shipped"),
                     "fine-tuned minus shipped SHINE", where, "-", "-", "-", "-", versus(pair)])
    return header, rows, data.get("device")


def render_closed_loop_pair(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.closed_loop_pair` JSON: per planner, each run's episodes per minute,
    ms per control period and success, then the paired difference of the second minus the
    first on the same episodes (a tie when its interval holds zero) and the mean time-to-goal
    difference over the episodes both finish."""
    header = ["planner", "run", "episodes", "episodes per minute", "ms per period",
              "steps the batch ran", "first call s", "success", "paired: second minus first",
              "time to goal: second minus first, s"]
    first, second = data["labels"]
    rows = []
    for planner, v in data["planners"].items():
        q = v["paired"]
        verdict = "tie" if q["tie"] else ("higher" if q["difference"] > 0 else "lower")
        paired = (f"{with_ci(q['difference'], q['ci'], 4)}: {verdict} (only {first} "
                  f"{q['only_' + first]}, only {second} {q['only_' + second]}, McNemar p = "
                  f"{q['mcnemar_p']:.2g})")
        for label in (first, second):
            r = v["runs"][label]
            rows.append([anchor(entry["id"], planner, label), planner, label,
                         str(r["episodes"]), fmt(r["episodes_per_minute"], 0),
                         fmt(r["ms_per_step"], 1),
                         "-" if r["steps_run"] is None else str(r["steps_run"]),
                         fmt(r["first_call_s"], 1), fmt(r["success_rate"], 4),
                         paired if label == second else "-",
                         fmt(v.get("time_to_goal_difference_s"), 2) if label == second
                         else "-"])
    return header, rows, data.get("device")


def render_mpc(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.mpc` mpc.json: the batched throughput rows (schedule, solves per
    second, feasibility), the single-solve latency and the quality against SLSQP."""
    header = ["what", "device", "batch", "schedule", "solves per s", "feasible",
              "iterations (mean / max)"]
    rows = []
    for r in data["throughput"]:
        rows.append([anchor(entry["id"], "batch", str(r["batch"])), "batched solve",
                     r["device"], str(r["batch"]), f"{r['schedule']}, unroll {r['stage_unroll']}",
                     fmt(r["solves_per_s"], 0), fmt(r["feasible_rate"]),
                     f"{r['iterations_mean']:.1f} / {r['iterations_max']}"])
    lat = data["latency"]
    rows.append([anchor(entry["id"], "latency"), f"one solve (median {lat['median_ms']:.2f} ms, "
                 f"p99 {lat['p99_ms']:.2f} ms)", lat["device"], "1",
                 data["mpc_config"]["schedule"], fmt(1e3 / lat["median_ms"], 0),
                 fmt(lat["feasible_rate"]),
                 f"{lat['iterations_mean']:.1f} / {lat['iterations_max']}"])
    q = data.get("quality")
    if q:
        rows.append([anchor(entry["id"], "quality"), "against SLSQP: relative cost gap median "
                     f"{q['gap_median']:.4f}, max {q['gap_max']:.4f} ({q['n_problems']} "
                     "problems)", "-", "-", "-", "-", fmt(q["feasible_rate"]),
                     f"{q['iterations_mean']:.1f} / {q['iterations_max']}"])
    return header, rows, data.get("default_device")


def render_profile(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.profile` profile.json: one row per part, phase and batch (phases are
    cumulative prefixes); time is the median of the repeats, the interval their range."""
    header = ["part", "phase", "batch", "ms per call [range of repeats]", "repeats",
              "compile s", "XLA FLOPs per item", "XLA bytes per item",
              "kernels per call (trip-weighted)"]
    rows = []
    for r in data["rows"]:
        batch = r["batch"]
        if r.get("seconds") is None:
            ms = "not timed"
        else:
            every = r.get("seconds_all") or []
            span = (min(every) * 1e3, max(every) * 1e3) if every else None
            ms = with_ci(r["seconds"] * 1e3, span, 2)
        cost = r.get("cost") or {}
        hlo = r.get("hlo") or {}
        rows.append([anchor(entry["id"], r["part"], r["phase"], str(batch)), r["part"],
                     r["phase"], str(batch), ms,
                     str(data["repeats"]) if r.get("seconds") is not None else "-",
                     fmt(r.get("lower_s", 0.0) + r.get("compile_s", 0.0), 1),
                     si(cost["flops"] / batch) if "flops" in cost else "-",
                     si(cost["bytes_accessed"] / batch) + "B" if "bytes_accessed" in cost else "-",
                     si(hlo.get("kernels_dynamic"))])
    return header, rows, data.get("device")


def render_replay_floor(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.replay_floor` replay_floor.json: per scene (then pooled) how many
    screened humans came closer to someone than the robot's contact distance."""
    distance = data["contact_distance"]
    header = ["scene", "screened humans", f"closer than {distance:.3f} m to someone",
              "rate [95% Wilson]", "median least distance m"]
    rows = [[anchor(entry["id"], scene), "pooled" if scene == "all" else scene, str(c["n"]),
             str(c["k"]), with_ci(c["rate"], c["ci95"]), fmt(c["median_nearest"])]
            for scene, c in data["scenes"].items()]
    return header, rows, None


def render_replay_split(data: dict, entry: dict) -> Rendered:
    """`shine bench --scenario replay` metrics.json: each planner's success on all episodes, on
    those whose recorded human kept clear of everyone, and on the rest (relative_to_human)."""
    header = ["planner", "all episodes [95% Wilson]", "human kept clear", "human came close",
              "humans closer than the contact distance"]
    rows = []
    for name, e in data["planners"].items():
        rel = e.get("relative_to_human") or {}
        if "success_human_clear" not in rel:
            raise ReportError(f"{entry['file']}: planner {name!r} has no success_human_clear "
                              "(a replay run from before it was recorded)")
        cell = lambda c: f"{with_ci(c['rate'], c['ci95'])} (n = {c['n']})"
        rows.append([anchor(entry["id"], name), name,
                     f"{with_ci(e['success_rate'], e['ci95']['success_rate'])} "
                     f"(n = {e['n_episodes']})",
                     cell(rel["success_human_clear"]), cell(rel["success_human_close"]),
                     cell(rel["human_contacts"])])
    return header, rows, data["run"].get("device")


def render_derivative_check(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.derivative_check` derivative_check.json: per derivative and
    reference, on the problems whose command depends on the pedestrians, the share agreeing
    within the tolerance (Wilson interval) and the median relative error."""
    from shine_sim.evaluation import stats

    tol = data["tolerance"]
    header = ["derivative, precision vs reference", "problems", f"agree within {tol:g}",
              "share [95% Wilson]", "median relative error", "omega's median"]
    rows = []
    for key, c in data["figures_nontrivial"].items():
        rows.append([anchor(entry["id"], key), key.replace("_", " "), str(c["n"]),
                     str(c["agreeing"]),
                     with_ci(c["share_agreeing"], stats.wilson_interval(c["agreeing"], c["n"]),
                             2),
                     f"{c['median_relative_error']:.2g}",
                     f"{c['per_output_median']['omega']:.2g}"])
    return header, rows, None


def render_candidate_ablation(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.candidate_ablation` candidate_ablation.json: per candidate switch
    and scene (then pooled), J_len's accuracy with its Wilson interval, the problems counted,
    J_len's errors and the share of problems with two or more classes."""
    header = ["setting", "scene", "J_len [95% Wilson]", "n", "J_len errors",
              ">= 2 classes [95% Wilson]"]
    rows = [[anchor(entry["id"], r["setting"], r["scene"]), r["setting"], r["scene"],
             with_ci(r["J_len"], r["J_len_ci"]), str(r["n"]), str(r["n_len_errors"]),
             with_ci(r["multi_class"], r["multi_class_ci"])] for r in data["rows"]]
    return header, rows, data.get("device")


def render_finetune(data: dict, entry: dict) -> Rendered:
    """`shine finetune` finetune.json: per DAgger round, the labelled decisions so far (new this
    round), the closed-loop loss on them before and after the round's Adam steps, and a uniform
    pick's loss on them (runs since 2026-12-25 10:15 UTC; '-' before)."""
    header = ["round", "labelled decisions (new)", "closed-loop loss before -> after",
              "a uniform pick's loss", "mean step loss (with the imitation term)", "finished",
              "run s"]
    report_ = data["report"]
    rows = []
    for r in report_["rounds"]:
        loss = (f"{r['closed_loop_loss_before']:.4f} -> {r['closed_loop_loss_after']:.4f}"
                if r.get("closed_loop_loss_before") is not None else "-")
        rows.append([anchor(entry["id"], str(r["round"])), str(r["round"]),
                     f"{r['labelled']} ({r.get('new', 0)})", loss,
                     fmt(r.get("closed_loop_loss_uniform"), 4), fmt(r.get("mean_step_loss"), 4),
                     "yes" if data.get("finished", True) else "no", fmt(report_["seconds"], 0)])
    return header, rows, None


def render_bench_logs(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.bench_logs` rows: outcomes read back from run logs whose own files
    were lost; each row's success minus the first row's (unpaired: Newcombe's interval for two
    independent rates; a tie where it holds 0)."""
    header = ["row", "world", "planner", "settings (--set)", "n", "success [95% Wilson]",
              "collisions", "active", "passive", "minus the first row, unpaired [95% CI]"]
    rows = []
    for i, r in enumerate(data["rows"]):
        diff = r.get("minus_first")
        cell = "-"
        if diff:
            cell = (f"{diff['difference']:+.3f} [{diff['ci'][0]:+.3f}, {diff['ci'][1]:+.3f}]"
                    f"{'' if diff['excludes_zero'] else ': tie'}")
        rows.append([anchor(entry["id"], str(i)), r["label"], r["world"] or "-", r["planner"],
                     ", ".join(r["sets"]) or "-", str(r["n"]),
                     with_ci(r["success"], r["success_ci"]), fmt(r["collision"]),
                     fmt(r["active"]), fmt(r["passive"]), cell])
    return header, rows, data.get("device")


def render_ci_time(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.ci_time` ci_time.json: CI's run on a clean clone, timed."""
    header = ["commit", "exit", "tests passed", "failed", "pytest s", "whole run s",
              "budget s", "within budget"]
    row = [anchor(entry["id"]), data["commit"][:7], str(data["returncode"]),
           str(data["passed"]), str(data["failed"]), fmt(data["pytest_s"], 0),
           fmt(data["wall_s"], 0), fmt(data["budget_s"], 0),
           "yes" if data["within_budget"] else "no"]
    return header, [row], None


def render_latency(data: dict, entry: dict) -> Rendered:
    """`shine latency` latency.json: one scene's full step, in process and through the exported
    artifact (p50 / p99 ms after compilation; how the paths were timed), and with --against
    the in-process step with that setting, timed in the same blocks."""
    header = ["path", "planner", "threads", "p50 ms", "p99 ms", "repeats", "timing",
              "p50 / in-process p50 [95% CI, paired blocks]"]
    threads = "one XLA thread" if data["single_thread"] else "XLA's default"

    def ratio(key):
        r = data.get(f"{key}_over_in_process")
        if r is None:
            return "-"
        return f"{with_ci(r['ratio'], r['ci'])}{': tie' if r['tie'] else ''}"

    keys = [k for k in ("in_process", "exported", "against") if k in data]
    name = lambda k: ("in-process with " + data[k]["label"] if k == "against"  # noqa: E731
                      else k.replace("_", "-"))
    rows = [[anchor(entry["id"], key.replace("_", "-")), name(key),
             data["planner"], threads, fmt(data[key]["p50_ms"], 2),
             fmt(data[key]["p99_ms"], 2), str(data["repeats"]),
             data.get("timing", "one path after the other"), ratio(key)]
            for key in keys]
    return header, rows, None


CROWD_FIELDS = ("strength", "range", "anisotropy_lambda", "speed_mean", "speed_std")


def render_crowd_search(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.crowd_realism --search` crowd_realism.json: per point with robot
    outcomes (the K best and the preset; without them the 5 best points) its rank, parameters,
    objective and three KS statistics, its median walking speed beside ETH/UCY's, then one row
    per planner: success and collisions [95% Wilson] and time to goal."""
    search = data["search"]
    header = ["point", "rank", "A m/s^2", "B m", "lambda", "speed mean m/s", "speed std m/s",
              "objective", "KS all", "KS head-on", "KS walking speed",
              "median walking speed m/s (ETH/UCY)", "planner", "n", "success [95% CI]",
              "collisions [95% CI]", "time to goal s"]
    key = lambda r: tuple(r[f] for f in CROWD_FIELDS)  # noqa: E731
    rank = {key(r): n for n, r in enumerate(search["rows"], 1)}
    by_key = {key(r): r for r in search["rows"]}
    outcomes = (data.get("robot_outcomes") or {}).get("points")
    if outcomes:
        points = [(name, by_key[key(o["point"])], o.get("planners") or {})
                  for name, o in outcomes.items()]
    else:
        points = [(f"top{n}", r, {}) for n, r in enumerate(search["rows"][:5], 1)]
    eth = search["eth_ucy_median_walking_speed"]
    rows = []
    for name, r, planners in points:
        ks = r["ks_distance"]
        crowd = [name, str(rank[key(r)]), *(f"{r[f]:g}" for f in CROWD_FIELDS),
                 fmt(r["objective"]), fmt(ks.get("all")), fmt(ks.get("head-on")),
                 fmt(r["ks_walking_speed"]), f"{r['median_walking_speed']:.2f} ({eth:.2f})"]
        for planner, p in (planners.items() if planners else [("-", None)]):
            robot = ["-"] * 4 if p is None else [
                str(p["n"]), with_ci(p["success"], p["success_ci95"], 2),
                with_ci(p["collision"], p["collision_ci95"], 2),
                with_ci(p["time_to_goal"], p.get("time_to_goal_ci95"), 1)]
            rows.append([anchor(entry["id"], name, planner), *crowd, planner, *robot])
    devices = sorted({o["device"] for o in (outcomes or {}).values() if o.get("device")})
    return header, rows, ", ".join(devices) or None


def render_drl_seeds(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.drl_seeds` drl_seeds.json: per checkpoint and crowd the corridor
    success with its Wilson interval, collisions, timeouts and time to goal, the training run's
    final circle-crossing evaluation and the ship rule's pick (it never looks at the corridor);
    then per crowd the trained seeds' spread."""
    header = ["checkpoint", "crowd", "n", "success [95% CI]", "collisions", "timeouts",
              "time to goal s", "training eval success / collisions", "ship rule"]
    pick = data["ship"]["pick"]
    rows = []
    for label, r in data["rows"].items():
        tf = r.get("training_final")
        train = f"{fmt(tf['success_rate'], 2)} / {fmt(tf['collision_rate'], 2)}" if tf else "-"
        for crowd in data["crowds"]:
            c = r["crowds"][crowd]
            rows.append([anchor(entry["id"], label, crowd), label, crowd, str(c["n"]),
                         with_ci(c["success"], c["success_ci95"]), fmt(c["collision"]),
                         fmt(c["timeout"]), fmt(c["time_to_goal"], 2), train,
                         "picked" if label == pick else "-"])
    for crowd in data["crowds"]:
        sp = data["spread"][crowd]
        if not sp["n_seeds"]:
            continue
        rows.append([anchor(entry["id"], "spread", crowd), f"{sp['n_seeds']} seeds: spread",
                     crowd, "-", f"{fmt(sp['min'])} to {fmt(sp['max'])} "
                     f"({'intervals overlap' if sp['overlap'] else 'intervals apart'})",
                     "-", "-", "-", "-", "-"])
    return header, rows, data.get("device")


def render_drl_train(data: dict, entry: dict) -> Rendered:
    """`shine train-drl --seeds` drl_seeds_train.json: per seed the greedy circle-crossing
    evaluation (the training run's own episodes) at the last evaluation, the lowest and highest
    success over the second half of training (how much one checkpoint is a draw), the steps and
    the wall time of the whole vmapped run."""
    header = ["seed", "final eval success / collisions / timeouts", "episodes",
              "success range over the second half", "gradient steps", "environment steps",
              "wall s (all seeds)"]
    rows = []
    for seed, run in sorted(data["runs"].items(), key=lambda kv: int(kv[0])):
        final, history = run["final"], run["history"]
        half = [h["success_rate"] for h in history if h["episode"] >= run["episodes"] / 2]
        spread = f"{fmt(min(half), 2)} to {fmt(max(half), 2)} ({len(half)} evaluations)" \
            if half else "-"
        rows.append([anchor(entry["id"], f"seed{seed}"), seed,
                     f"{fmt(final['success_rate'], 2)} / {fmt(final['collision_rate'], 2)} / "
                     f"{fmt(final['timeout_rate'], 2)}", fmt(run["episodes"], 0), spread,
                     fmt(run["gradient_steps"], 0), fmt(run["env_steps"], 0),
                     fmt(data["wall_s"], 0)])
    return header, rows, data.get("device")


def render_attack(data: dict, entry: dict) -> Rendered:
    """`shine attack` attack.json: per arm its closed-loop evaluations, validated failures, the
    rate per 1,000 with its exact (Clopper-Pearson) interval, Fisher's exact p against the
    i.i.d. arm and the rate ratio; the rounds run and why they stopped."""
    header = ["arm", "objective", "evaluations", "validated failures", "per 1,000 [95% exact]",
              "Fisher p vs i.i.d.", "ratio vs i.i.d.", "rounds (stopped by)"]
    arms, rounds = data["arms"], data.get("rounds") or {}
    stop = f"{rounds.get('rounds', 1)} ({rounds.get('stopped', '-')})"
    rows = []
    for arm in data["run"]["arms"]:
        a = arms[arm]
        fisher = (a.get("fisher_vs_iid") or {}).get("p_two_sided")
        rows.append([anchor(entry["id"], arm), arm, data["run"].get("objective", "margin"),
                     fmt(a["evaluations"], 0), str(a["failures"]),
                     with_ci(a["per_1000"], a["per_1000_exact_interval"], 1),
                     fmt(fisher) if arm != "iid" else "-",
                     fmt(a.get("ratio_vs_iid"), 2) if arm != "iid" else "-", stop])
    return header, rows, (data.get("wall_time") or {}).get("device")


def render_tune(data: dict, entry: dict) -> Rendered:
    """`shine tune` tune.json: the held-out closed loop before and after each run (Adam with its
    estimator, the (1+1)-ES and CMA-ES at equal cost): the tuned planning allowance and speed
    limit, success and collisions [95% Wilson], time to goal and jerk; the paired change of
    success [95%] with McNemar's p, of time to goal (episodes that succeed both times) and the
    verdict against issue 39's target; the training objective on one batch of the held-out
    seed's episodes. A run without the held-out loop (`--no-eval`) has "-" in its columns."""
    header = ["run", "pedestrian_margin m", "v_max m/s", "n", "success [95% CI]",
              "collisions [95% CI]", "time to goal s", "jerk", "success change [95%]",
              "McNemar p", "time to goal change [95%]", "cost (forward-eq.)",
              "objective (eval seed)", "verdict"]
    held = data.get("held_out") if isinstance(data.get("held_out"), dict) else {}
    paired = data.get("paired") or {}
    objective = data.get("objective_on_eval_seed") or {}
    rows = []
    for run in ("before", *data["runs"]):
        h = held.get(run)
        theta = data["theta_before"] if run == "before" else data["runs"][run]["theta_after"]
        pr = paired.get(run) or {}
        tc = pr.get("time_change") or {}
        label = run if run == "before" else f"{run} ({data['estimator']})" if run == "adam" \
            else {"cma": "CMA-ES"}.get(run, "(1+1)-ES")
        rows.append([
            anchor(entry["id"], run), label, fmt(theta.get("pedestrian_margin")),
            fmt(theta.get("v_max"), 2), str(h["episodes"]) if h else "-",
            with_ci(h["success"]["rate"], h["success"]["interval"]) if h else "-",
            with_ci(h["collision"]["rate"], h["collision"]["interval"]) if h else "-",
            fmt(h["time_to_goal"]["mean"], 2) if h else "-", fmt(h["jerk"]["mean"]) if h else "-",
            with_ci(pr["success_change"]["mean"], pr["success_change"]["interval"])
            if pr else "-", fmt(pr.get("mcnemar_p")),
            with_ci(100 * tc["relative"], [100 * x for x in tc["relative_interval"]], 1) + " %"
            if tc else "-",
            fmt(data["runs"][run]["cost_forward_equivalents"], 1) if run != "before" else "-",
            fmt(objective.get(run), 4),
            (data.get("verdict") or {}).get(run, {}).get("line", "-").split(":")[0]])
    return header, rows, data.get("device")


def render_tune_compare(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.tune_compare` output: per tuned theta (each tune run's, beside the
    configured "before") its cost in forward-equivalents, the speed limit and planning
    allowance, the tune objective on the same held-out episodes and its paired difference
    from before [95% t]."""
    header = ["run", "cost (forward-eq.)", "pedestrian_margin m", "v_max m/s",
              f"objective ({data['episodes']} held-out episodes)", "minus before [95%]"]
    rows = []
    for i, r in enumerate(data["rows"]):
        rows.append([anchor(entry["id"], f"{i}-{r['run']}"), r["label"],
                     fmt(r["cost"], 1) if r["run"] != "before" else "-",
                     fmt(r["theta"].get("pedestrian_margin")), fmt(r["theta"].get("v_max"), 2),
                     fmt(r["objective"], 4),
                     with_ci(r["difference"], r["interval"], 4) if r["run"] != "before"
                     else "-"])
    return header, rows, data.get("device")


def render_tune_window(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.tune_window` tune_window.json: per truncation window, the batch
    gradient's norm, its finite episodes, its cosine and relative error against the untruncated
    and the smoothed gradient, the median per-episode cosine, the wall time; the recommended
    window marked."""
    def pair(c):
        if not c or c.get("cosine") is None:
            return "-"
        return f"{c['cosine']:.2f} / {c['relative_error']:.2f}"

    header = ["diff.window", "|gradient|", "finite episodes",
              "vs untruncated: cosine / rel. error", "vs smoothed: cosine / rel. error",
              "median episode cosine vs untruncated", "s"]
    rows = []
    for w in data["windows"]:
        mark = " (recommended)" if w["window"] == data.get("recommended_window") else ""
        rows.append([anchor(entry["id"], str(w["window"])), f"{w['window']}{mark}",
                     f"{w['norm']:.3g}", f"{w['episodes_finite']} / {data['episodes']}",
                     pair(w.get("vs_untruncated")), pair(w.get("vs_smoothed")),
                     fmt(w.get("episode_cosine_vs_untruncated_median"), 2),
                     fmt(w["seconds"], 1)])
    sm = data["smoothed"]
    rows.append([anchor(entry["id"], "smoothed"),
                 f"smoothed ({sm['samples']} pairs, sigma {sm['sigma']:g})",
                 f"{sm['norm']:.3g}", "-", "-", "-", "-", fmt(sm["seconds"], 1)])
    return header, rows, data.get("device")


def render_stage_kernels(data: dict, entry: dict) -> Rendered:
    """`python -m benchmarks.stage_kernels` stage_kernels.json: per batch, algebra and kernel
    variant the median ms per call of the Riccati pass and of the six rollouts, the Riccati
    kernel's layout and kernel apart, and the largest difference from the scalar algebra."""
    header = ["batch", "algebra", "kernel variant", "Riccati ms (layout / kernel)",
              "six rollouts ms", "largest relative difference from scalar (gains / rollouts)"]
    rows = []
    for r in data["rows"]:
        parts = (f" ({r['riccati_layout_ms']:.3f} / {r['riccati_kernel_ms']:.3f})"
                 if "riccati_kernel_ms" in r else "")
        rows.append([anchor(entry["id"], str(r["batch"]), r["algebra"], r.get("variant") or ""),
                     str(r["batch"]), r["algebra"], r.get("variant") or "-",
                     f"{r['riccati_ms']:.3f}{parts}", f"{r['forward_ms']:.3f}",
                     f"{r['max_rel_diff_gains']:.1e} / {r['max_rel_diff_rollouts']:.1e}"])
    return header, rows, data.get("device")


RENDERERS: dict[str, Callable[[dict, dict], Rendered]] = {
    "metrics": render_metrics,
    "table1": render_table1,
    "worlds": render_worlds,
    "branches": render_branches,
    "headroom": render_headroom,
    "finetune_eval": render_finetune_eval,
    "latency": render_latency,
    "mpc": render_mpc,
    "closed_loop_pair": render_closed_loop_pair,
    "profile": render_profile,
    "replay_floor": render_replay_floor,
    "replay_split": render_replay_split,
    "derivative_check": render_derivative_check,
    "candidate_ablation": render_candidate_ablation,
    "ci_time": render_ci_time,
    "bench_logs": render_bench_logs,
    "finetune": render_finetune,
    "crowd_search": render_crowd_search,
    "drl_seeds": render_drl_seeds,
    "drl_train": render_drl_train,
    "attack": render_attack,
    "tune": render_tune,
    "tune_window": render_tune_window,
    "tune_compare": render_tune_compare,
    "stage_kernels": render_stage_kernels,
}


# ---------------------------------------------------------------------------------------------
# The manifest and the page


def load_manifest(path: Path = MANIFEST) -> dict:
    """The checked manifest: {"topic": [...], "result": [...], "unkept": [...]}."""
    try:
        manifest = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ReportError(f"{path}: no such manifest") from None
    except tomllib.TOMLDecodeError as e:
        raise ReportError(f"{path}: {e}") from None
    extra = set(manifest) - {"topic", "result", "unkept"}
    if extra:
        raise ReportError(f"{path}: unknown table(s) {sorted(extra)}")
    topics = manifest.get("topic", [])
    ids = [t.get("id") for t in topics]
    for t in topics:
        _check_keys(path, "topic", t, TOPIC_KEYS, {"id", "title"})
    seen = set()
    for r in manifest.get("result", []):
        _check_keys(path, "result", r, RESULT_KEYS, RESULT_REQUIRED)
        if r["id"] in seen:
            raise ReportError(f"{path}: result id {r['id']!r} appears twice")
        seen.add(r["id"])
        if r["topic"] not in ids:
            raise ReportError(f"{path}: result {r['id']!r} names unknown topic {r['topic']!r}")
        if r["kind"] not in RENDERERS:
            raise ReportError(f"{path}: result {r['id']!r} has unknown kind {r['kind']!r} "
                              f"(known: {', '.join(sorted(RENDERERS))})")
        if not re.fullmatch(r"\d{4}-\d{2}-\d{2}", r["date"]):
            raise ReportError(f"{path}: result {r['id']!r} date {r['date']!r} is not YYYY-MM-DD")
    for u in manifest.get("unkept", []):
        _check_keys(path, "unkept", u, UNKEPT_KEYS, UNKEPT_KEYS)
    return {"topic": topics, "result": manifest.get("result", []),
            "unkept": manifest.get("unkept", [])}


def _check_keys(path, what, item, allowed, required):
    name = item.get("id") or item.get("heading") or "?"
    unknown = set(item) - allowed
    if unknown:
        raise ReportError(f"{path}: {what} {name!r} has unknown key(s) {sorted(unknown)}")
    missing = required - set(item)
    if missing:
        raise ReportError(f"{path}: {what} {name!r} lacks {sorted(missing)}")


def read_result(entry: dict, results: Path = RESULTS) -> dict:
    path = results / entry["file"]
    if not path.is_file():
        raise ReportError(f"results/{entry['file']} (result {entry['id']!r}): no such file")
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise ReportError(f"results/{entry['file']}: {size} bytes, over the store's "
                          f"{MAX_BYTES} (keep headline JSON only)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ReportError(f"results/{entry['file']}: not JSON ({e})") from None


def render_entry(entry: dict, data: dict) -> Rendered:
    """The entry's table through its kind's renderer; a malformed file is a one-line error."""
    try:
        renderer = RENDERERS[entry["kind"]]
    except KeyError:
        raise ReportError(f"result {entry['id']!r}: unknown kind {entry['kind']!r} "
                          f"(known: {', '.join(sorted(RENDERERS))})") from None
    try:
        return renderer(data, entry)
    except (KeyError, TypeError, IndexError) as e:
        raise ReportError(f"results/{entry['file']}: not a {entry['kind']} file "
                          f"({type(e).__name__}: {e})") from None


def provenance(n: int, entry: dict, recorded: str | None) -> str:
    commit = entry["commit"]
    if commit == "unrecorded" and entry.get("committed_in"):
        commit = f"unrecorded (file added in {entry['committed_in']})"
    device = entry["device"] + (f" (the file records: {recorded})" if recorded else "")
    return (f"{n}. {entry['title']}: [`results/{entry['file']}`](results/{entry['file']}), "
            f"kind `{entry['kind']}`; `{entry['command']}`; commit {commit}; {device}; "
            f"{entry['date']}.")


HEADER = f"""# Benchmarks

This page is generated from the result files in [results/](results/) and their manifest,
[results/index.toml](results/index.toml), by `{PROG}`; do not edit it by hand. To change
a figure, add its result file, register it in the manifest and rerun the command;
`{PROG} --check` (and CI) fails when this page differs from the render. Every row
traces to one file: its last column numbers the source, listed under the table with the command
that wrote it, the commit, the device and the date. Intervals are 95 % (Wilson for rates, as
stored otherwise). A reference value inside our interval is written as a tie, and so is a
paired difference whose interval holds zero. The reference is the SHINE paper
([docs/reference.md](docs/reference.md)).

The dated lab notebook this page replaces, with every earlier figure, is
[{HISTORY}]({HISTORY}); the topics measured only there are listed at the end."""


def render(manifest: dict, results: Path = RESULTS, history: Path | None = None) -> str:
    """The whole page (deterministic: manifest order, no clock)."""
    out = [HEADER]
    for topic in manifest["topic"]:
        entries = [r for r in manifest["result"] if r["topic"] == topic["id"]]
        if not entries:
            continue
        kinds = sorted({r["kind"] for r in entries})
        if len(kinds) > 1:
            raise ReportError(f"topic {topic['id']!r} mixes kinds {kinds}: one table per topic")
        out += ["", f"## {topic['title']}"]
        if topic.get("note"):
            out += ["", " ".join(topic["note"].split())]
        header, rows, sources = None, [], []
        for n, entry in enumerate(entries, 1):
            h, entry_rows, recorded = render_entry(entry, read_result(entry, results))
            header = h
            for row in entry_rows:
                key, cells = row[0], row[1:]
                cells[0] = f'<a id="{key}"></a>{cells[0]}'
                rows.append([*cells, f"[{n}](#{anchor('source', entry['id'])})"])
            sources.append(f'<a id="{anchor("source", entry["id"])}"></a>'
                           + provenance(n, entry, recorded))
        out += ["", *table([*header, "source"], rows), "", "Sources:", "", *sources]
    out += ["", *render_unkept(manifest["unkept"], history)]
    return "\n".join(out) + "\n"


def render_unkept(unkept: list[dict], history: Path | None = None) -> list[str]:
    """The section of topics whose latest figures are prose in the history page; each heading
    must exist there (its link is GitHub's anchor of it)."""
    history = history or ROOT / HISTORY
    try:
        text = history.read_text()
    except FileNotFoundError:
        raise ReportError(f"{history}: no such history page") from None
    headings = {re.sub(r"^#+\s*", "", line).strip()
                for line in text.splitlines() if line.startswith("#")}
    lines = ["## Not yet kept as data", "",
             "The latest figures of these topics exist only as prose in the history page; they "
             "come back here when their result files are added to results/.", ""]
    for u in unkept:
        if u["heading"] not in headings:
            raise ReportError(f"unkept topic: no heading {u['heading']!r} in {HISTORY}")
        lines.append(f"- [{u['heading']}]({HISTORY}#{gfm_slug(u['heading'])}): {u['what']}")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    g = p.add_mutually_exclusive_group()
    g.add_argument("--check", action="store_true",
                   help="compare BENCHMARKS.md with the render; exit 1 when they differ")
    g.add_argument("--stdout", action="store_true", help="print the page, write nothing")
    args = p.parse_args(argv)
    try:
        page = render(load_manifest(MANIFEST), RESULTS)
    except ReportError as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2
    if args.check:
        current = PAGE.read_text() if PAGE.is_file() else None
        if current != page:
            what = "missing" if current is None else "stale"
            print(f"{PROG}: BENCHMARKS.md is {what}; run `{PROG}` and commit it",
                  file=sys.stderr)
            return 1
        return 0
    if args.stdout:
        sys.stdout.write(page)
        return 0
    PAGE.write_text(page)
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
