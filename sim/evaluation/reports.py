"""Benchmark summaries, the paper's tables and the result files (numpy; docs/metrics.md).

Per-episode values come from shine_sim.evaluation.episode_metrics, intervals from
shine_sim.evaluation.stats.

Guidance statistics (`summarize_guidance`) of the per-episode guidance counts:
- classes_per_replan = sum n_classes / replans; multi_class_share = replans with > 1 class /
  replans; differs_from_len_share, differs_from_straight_share = such replans / replans that
  follow a class (has_class), all pooled over the episodes' replans;
  class_changes_per_episode = mean over episodes of the class_changed steps; class_lost_share =
  replans on which the class followed before was known but no candidate continued it / replans
  (pooled; the consistency factor and the dwell then have nothing to hold on to).
- 95% intervals are clustered by episode (replans of one episode are not independent): the
  pooled ratios get the ratio estimator's linearised (cluster-robust) standard error over
  episodes, se = sqrt(sum_e (y_e - R x_e)^2 / (E (E - 1))) / mean_e x_e, with the Student t
  quantile of E - 1 degrees of freedom (`ratio_interval`), clipped to [0, 1] for shares and at 0
  for classes per replan; the changes per episode get `mean_interval`. The interval has zero
  width when every episode has the same ratio (e.g. no replan ever differs): a lower bound on
  the uncertainty of rare events.

Aggregation (numpy; `summarize`, `table2`, `results_json`, `to_csv`, `markdown_tables`):
- rates (success, collision, timeout, passing fractions): 95% Wilson score intervals; passing
  fractions pool the encounters of all episodes (all outcomes), so their intervals treat
  encounters as independent (approximate).
- means: 95% Student t intervals, mean +- t_{0.975, n-1} s / sqrt(n) (t quantile: exact for
  n - 1 <= 2, else a Cornish-Fisher expansion, error < 4e-3), the lower bound clipped at 0 (all
  these metrics are non-negative); n = 1 gives no interval (None).
- motion metrics (path length ... jerk) are averaged over successful episodes (as the paper's
  Table II; `motion_over="all"` uses every episode); time to goal always over successes.
- relative values divide by the reference planner's mean (Social Force robot by default);
  success, collision and timeout rates stay absolute. NaN (no sample) becomes null in JSON.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from shine_jax import atomic
from shine_sim.evaluation.episode_metrics import (
    EPISODE_KEYS,
    GUIDANCE_EPISODE_KEYS,
    PASSING_KEYS,
    MetricsConfig,
)
from shine_sim.evaluation.stats import mean_interval, ratio_interval, wilson_interval

RATE_METRICS = ("success_rate", "collision_rate", "timeout_rate")
MOTION_METRICS = ("path_length", "time_to_goal", "avg_speed", "path_irregularity",
                  "avg_angular_velocity", "avg_acceleration", "avg_jerk")
TABLE_METRICS = RATE_METRICS + MOTION_METRICS
GUIDANCE_KEYS = ("classes_per_replan", "multi_class_share", "differs_from_len_share",
                 "differs_from_straight_share", "class_changes_per_episode", "class_lost_share")
GUIDANCE_LABELS = {"classes_per_replan": "classes per replan",
                   "multi_class_share": "replans with > 1 class",
                   "differs_from_len_share": "differs from J_len",
                   "differs_from_straight_share": "differs from straight",
                   "class_changes_per_episode": "class changes per episode",
                   "class_lost_share": "replans that lost the class"}

# Our planner names -> the paper's column names.
PLANNER_LABELS = {"social_force": "Social Force", "drl": "DRL", "lmpcc": "LMPCC",
                  "gmpcc": "Guidance-MPCC", "shine": "SHINE"}

# Table II (corridor, 50 scenarios): rates absolute, other rows / the Social Force robot's.
PAPER_TABLE2 = {
    "Social Force": {"success_rate": 0.74, "collision_rate": 0.26, "path_length": 1.000,
                     "time_to_goal": 1.000, "avg_speed": 1.000, "path_irregularity": 1.000,
                     "avg_angular_velocity": 1.000, "avg_acceleration": 1.000,
                     "avg_jerk": 1.000},
    "DRL": {"success_rate": 0.90, "collision_rate": 0.10, "path_length": 1.014,
            "time_to_goal": 0.997, "avg_speed": 1.005, "path_irregularity": 2.093,
            "avg_angular_velocity": 2.662, "avg_acceleration": 1.537, "avg_jerk": 1.673},
    "LMPCC": {"success_rate": 0.98, "collision_rate": 0.02, "path_length": 1.010,
              "time_to_goal": 1.052, "avg_speed": 0.968, "path_irregularity": 0.793,
              "avg_angular_velocity": 0.389, "avg_acceleration": 1.116, "avg_jerk": 1.080},
    "SHINE": {"success_rate": 0.98, "collision_rate": 0.02, "path_length": 1.009,
              "time_to_goal": 1.003, "avg_speed": 1.010, "path_irregularity": 0.814,
              "avg_angular_velocity": 0.311, "avg_acceleration": 0.805, "avg_jerk": 0.760},
}
# Table III (real pedestrians): fractions of encounters.
PAPER_TABLE3 = {
    "Guidance-MPCC": {"left": 0.437, "right": 0.563, "before": 0.596, "after": 0.404},
    "SHINE": {"left": 0.463, "right": 0.538, "before": 0.329, "after": 0.671},
}
COLUMN_ORDER = ("Social Force", "DRL", "LMPCC", "Guidance-MPCC", "SHINE")  # table columns
METRIC_LABELS = {"success_rate": "success rate (up)", "collision_rate": "collision rate (down)",
                 "timeout_rate": "timeout rate", "path_length": "avg path length",
                 "time_to_goal": "avg time to goal", "avg_speed": "avg speed (up)",
                 "path_irregularity": "path irregularity",
                 "avg_angular_velocity": "avg angular velocity",
                 "avg_acceleration": "avg acceleration", "avg_jerk": "avg jerk"}


def summarize_guidance(per_episode: Mapping[str, Any], level: float = 0.95) -> dict[str, Any]:
    """Closed-loop guidance statistics of one planner (module docstring).

    per_episode: dict of (E,) counts (GUIDANCE_EPISODE_KEYS, e.g. from
    `episode_metrics.batch_guidance`).
    Returns {key: value for GUIDANCE_KEYS, "ci95": {key: (lo, hi)}, "n_episodes", "n_replans",
    "n_replans_with_class"} (NaN where there is no sample).
    """
    ep = {k: np.asarray(per_episode[k], np.float64).reshape(-1) for k in GUIDANCE_EPISODE_KEYS}
    ratios = {"classes_per_replan": ("n_classes_total", "n_replans", math.inf),
              "multi_class_share": ("n_multi_class", "n_replans", 1.0),
              "class_lost_share": ("n_class_lost", "n_replans", 1.0),
              "differs_from_len_share": ("n_differs_from_len", "n_with_class", 1.0),
              "differs_from_straight_share": ("n_differs_from_straight", "n_with_class", 1.0)}
    clip = lambda x, hi: x if not math.isfinite(x) else min(max(x, 0.0), hi)  # noqa: E731
    out, ci = {}, {}
    for key, (num, den, hi) in ratios.items():
        out[key], (lo, up) = ratio_interval(ep[num], ep[den], level)
        ci[key] = (clip(lo, hi), clip(up, hi))
    out["class_changes_per_episode"], (lo, up) = mean_interval(ep["n_class_changes"], level)
    ci["class_changes_per_episode"] = (clip(lo, math.inf), up)
    out["ci95"] = ci
    out["n_episodes"] = int(ep["n_replans"].size)
    out["n_replans"] = int(np.sum(ep["n_replans"]))
    out["n_replans_with_class"] = int(np.sum(ep["n_with_class"]))
    return out


def summarize(per_episode: Mapping[str, Any], motion_over: str = "success") -> dict[str, Any]:
    """Means and 95% intervals of one planner's episodes.

    per_episode: dict of (E,) arrays (keys EPISODE_KEYS, e.g. from `episode_metrics.batch_metrics`);
    motion_over: "success" (the paper's choice) or "all", the episodes the motion metrics average.
    Returns {"n_episodes", "n_success", "motion_over", "mean": {metric}, "ci95": {metric: (lo,
    hi)}, "n": {metric}, "passing": {left, right, before, after}, "passing_ci95", "n_encounters",
    "contacts": {active, passive (rates per episode), active_ci95, passive_ci95}} with metric in
    TABLE_METRICS (NaN where there is no sample).
    """
    if motion_over not in ("success", "all"):
        raise ValueError(f"motion_over must be 'success' or 'all', got {motion_over!r}")
    ep = {k: np.asarray(v).reshape(-1) for k, v in per_episode.items()}
    success = ep["success"].astype(bool)
    n_episodes = int(success.size)
    mean, ci, count = {}, {}, {}
    for rate, key in zip(RATE_METRICS, ("success", "collision", "timeout"), strict=True):
        k = int(np.sum(ep[key].astype(bool)))
        mean[rate] = k / n_episodes if n_episodes else math.nan
        ci[rate] = wilson_interval(k, n_episodes)
        count[rate] = n_episodes
    for metric in MOTION_METRICS:
        sel = success if (motion_over == "success" or metric == "time_to_goal") else \
            np.ones_like(success)
        mean[metric], (lo, hi) = mean_interval(ep[metric][sel])
        ci[metric] = (max(lo, 0.0) if math.isfinite(lo) else lo, hi)  # metrics are >= 0
        count[metric] = int(np.sum(sel))
    n_enc = int(np.sum(ep["n_encounters"]))
    fractions, fraction_ci = {}, {}
    for key in PASSING_KEYS:
        k = int(np.sum(ep[f"n_{key}"]))
        fractions[key] = k / n_enc if n_enc else math.nan
        fraction_ci[key] = wilson_interval(k, n_enc)
    contacts = {}
    for kind in ("active", "passive"):
        key = f"{kind}_collision"
        k = int(np.sum(ep[key].astype(bool))) if key in ep else 0
        contacts[kind] = k / n_episodes if n_episodes else math.nan
        contacts[f"{kind}_ci95"] = wilson_interval(k, n_episodes)
    return {"n_episodes": n_episodes, "n_success": int(np.sum(success)),
            "motion_over": motion_over, "mean": mean, "ci95": ci, "n": count,
            "passing": fractions, "passing_ci95": fraction_ci, "n_encounters": n_enc,
            "contacts": contacts}


def table2(results: Mapping[str, Mapping[str, Any]],
           reference: str = "social_force") -> dict[str, dict[str, Any]]:
    """Table II values per planner: absolute and relative to the reference planner's mean.

    results: {planner: `summarize` output}. Returns {planner: {"absolute": {metric},
    "relative": {metric}, "ci95": {metric: (lo, hi)}, "relative_ci95": {metric: (lo, hi)}}};
    rates stay absolute in "relative"; NaN where the reference is missing or its mean is 0.
    """
    ref = results.get(reference)
    out = {}
    for name, summary in results.items():
        absolute = dict(summary["mean"])
        rel, rel_ci = {}, {}
        for metric in TABLE_METRICS:
            lo, hi = summary["ci95"][metric]
            if metric in RATE_METRICS:
                rel[metric], rel_ci[metric] = absolute[metric], (lo, hi)
                continue
            base = ref["mean"][metric] if ref is not None else math.nan
            scale = 1.0 / base if (math.isfinite(base) and base != 0.0) else math.nan
            rel[metric] = absolute[metric] * scale
            rel_ci[metric] = (lo * scale, hi * scale)
        out[name] = {"absolute": absolute, "relative": rel, "ci95": dict(summary["ci95"]),
                     "relative_ci95": rel_ci}
    return out


def json_safe(x: Any) -> Any:
    """JSON-ready copy: floats with NaN/inf -> None; tuples -> lists; numpy scalars -> Python."""
    if isinstance(x, Mapping):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def results_json(results: Mapping[str, Mapping[str, Any]],
                 reference: str = "social_force") -> dict[str, Any]:
    """The benchmark result document {"planners": {name: {...}}} (JSON-ready, NaN -> None).

    Per planner: the TABLE_METRICS means, "passing" {left, right, before, after}, "ci95"
    {metric or passing_<key>: [lo, hi]}, "relative" {metric: value} (Table II), "n_episodes"
    and "guidance": the summary's "guidance" entry (`summarize_guidance`, set by the caller for
    planners that use guidance), else None.
    """
    rel = table2(results, reference)
    planners = {}
    for name, summary in results.items():
        entry = {metric: summary["mean"][metric] for metric in TABLE_METRICS}
        entry["passing"] = {key: summary["passing"][key] for key in PASSING_KEYS}
        ci = {metric: list(summary["ci95"][metric]) for metric in TABLE_METRICS}
        ci.update({f"passing_{key}": list(summary["passing_ci95"][key]) for key in PASSING_KEYS})
        entry["ci95"] = ci
        entry["relative"] = dict(rel[name]["relative"])
        entry["n_episodes"] = int(summary["n_episodes"])
        entry["guidance"] = summary.get("guidance")
        if summary.get("relative_to_human") is not None:
            entry["relative_to_human"] = summary["relative_to_human"]
        contacts = summary.get("contacts", {})
        entry["contacts"] = {k: contacts.get(k) for k in ("active", "passive")}
        for k in ("active", "passive"):
            if f"{k}_ci95" in contacts:
                ci[f"{k}_contacts"] = list(contacts[f"{k}_ci95"])
        planners[name] = entry
    return json_safe({"planners": planners})


# ----------------------------------------------------------------------------- files


def write_json(result: Mapping[str, Any], path: str | os.PathLike) -> str:
    """Write `results_json` output atomically (strict JSON: NaN written as null)."""
    text = json.dumps(json_safe(result), indent=2, allow_nan=False) + "\n"
    return os.fspath(atomic.write_text(path, text))


def csv_rows(result: Mapping[str, Any]) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows) of the flat CSV: one row per planner."""
    columns = ["planner", "n_episodes", *TABLE_METRICS]
    columns += [f"passing_{k}" for k in PASSING_KEYS]
    ci_keys = [*TABLE_METRICS, *(f"passing_{k}" for k in PASSING_KEYS)]
    columns += [f"{k}_ci95_{side}" for k in ci_keys for side in ("lo", "hi")]
    columns += [f"relative_{k}" for k in TABLE_METRICS]
    columns += [f"guidance_{k}{suffix}" for k in GUIDANCE_KEYS
                for suffix in ("", "_ci95_lo", "_ci95_hi")]
    rows = []
    for name, entry in result["planners"].items():
        row = {"planner": name, "n_episodes": entry["n_episodes"]}
        row.update({k: entry[k] for k in TABLE_METRICS})
        row.update({f"passing_{k}": entry["passing"][k] for k in PASSING_KEYS})
        for k in ci_keys:
            lo, hi = entry["ci95"].get(k, (None, None))
            row[f"{k}_ci95_lo"], row[f"{k}_ci95_hi"] = lo, hi
        row.update({f"relative_{k}": entry["relative"].get(k) for k in TABLE_METRICS})
        guide = entry.get("guidance") or {}
        for k in GUIDANCE_KEYS:
            lo, hi = (guide.get("ci95") or {}).get(k, (None, None))
            row.update({f"guidance_{k}": guide.get(k), f"guidance_{k}_ci95_lo": lo,
                        f"guidance_{k}_ci95_hi": hi})
        rows.append({k: ("" if v is None else v) for k, v in row.items()})
    return columns, rows


def to_csv(result: Mapping[str, Any], path: str | os.PathLike) -> str:
    """Write the result as CSV (one row per planner, flat columns, empty cells for null)."""
    columns, rows = csv_rows(json_safe(result))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return os.fspath(atomic.write_text(path, buf.getvalue()))


def episodes_csv(per_episode: Mapping[str, Mapping[str, Any]],
                 path: str | os.PathLike) -> str:
    """Write one row per (planner, episode): planner, episode (index into the seeded scenario
    list), outcome (success / collision / timeout), then the other EPISODE_KEYS."""
    columns = ["planner", "episode", "outcome", *EPISODE_KEYS[3:]]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for name, ep in per_episode.items():
        ep = {k: np.asarray(v).reshape(-1) for k, v in ep.items()}
        outcome = np.where(ep["success"], "success",
                           np.where(ep["collision"], "collision", "timeout"))
        for e in range(outcome.size):
            values = [ep[k][e].item() for k in EPISODE_KEYS[3:]]
            writer.writerow([name, e, outcome[e],
                             *(f"{v:.6g}" if isinstance(v, float) else v for v in values)])
    return os.fspath(atomic.write_text(path, buf.getvalue()))


def _fmt(x: Any, ci: Any = None) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    text = f"{x:.3f}"
    if ci is not None and all(v is not None for v in ci):
        text += f" [{ci[0]:.3f}, {ci[1]:.3f}]"
    return text


def _relative_ci(entry: Mapping[str, Any], metric: str) -> Any:
    """The 95% interval on the relative scale (the reference mean taken as exact)."""
    lo, hi = entry["ci95"].get(metric, (None, None))
    if metric in RATE_METRICS:
        return None if None in (lo, hi) else (lo, hi)
    value, rel = entry.get(metric), entry["relative"].get(metric)
    if None in (lo, hi, value, rel) or value == 0:
        return None
    return (lo * rel / value, hi * rel / value)


def markdown_tables(result: Mapping[str, Any], path: str | os.PathLike | None = None) -> str:
    """Tables II and III in markdown, the paper's values beside ours; optionally written to path.

    Ours: the relative value [95% interval] (rates absolute). Paper-only columns (DRL) and our
    planners without a paper column are shown as they are.
    """
    result = json_safe(result)
    planners = result["planners"]
    label = lambda name: PLANNER_LABELS.get(name, name)
    columns = []  # (header, values {metric: text})
    ours_by_label = {label(n): n for n in planners}
    order = list(COLUMN_ORDER) + [lab for lab in ours_by_label if lab not in COLUMN_ORDER]
    for lab in order:
        if lab in PAPER_TABLE2:
            columns.append((f"{lab} (paper)", {m: _fmt(v) for m, v in PAPER_TABLE2[lab].items()}))
        if lab in ours_by_label:
            entry = planners[ours_by_label[lab]]
            cells = {m: _fmt(entry["relative"].get(m), _relative_ci(entry, m))
                     for m in TABLE_METRICS}
            columns.append((f"{lab} (ours, n={entry['n_episodes']})", cells))
    metrics = TABLE_METRICS
    scenario = result.get("config", {}).get("scenario", "corridor")
    where = ("corridor benchmark" if scenario == "corridor"
             else f"{scenario} scenario (the paper's columns: its corridor)")
    lines = [f"Table II: {where} (rates absolute; other rows / the Social Force "
             "robot's mean; ours: value [95% CI]).", "",
             "| metric | " + " | ".join(h for h, _ in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for m in metrics:
        lines.append(f"| {METRIC_LABELS[m]} | " + " | ".join(c.get(m, "-") for _, c in columns)
                     + " |")
    lines += ["", "Table III: passing behaviour (fraction of encounters; paper: real "
              "pedestrians, ours: simulated).", "",
              "| method | left | right | before | after |", "|---|---|---|---|---|"]
    for lab in order:
        if lab in PAPER_TABLE3:
            vals = PAPER_TABLE3[lab]
            lines.append(f"| {lab} (paper) | " + " | ".join(_fmt(vals[k]) for k in PASSING_KEYS)
                         + " |")
        if lab in ours_by_label:
            entry = planners[ours_by_label[lab]]
            cells = [_fmt(entry["passing"][k], entry["ci95"].get(f"passing_{k}"))
                     for k in PASSING_KEYS]
            lines.append(f"| {lab} (ours, n={entry['n_episodes']}) | " + " | ".join(cells) + " |")
    with_contacts = [lab for lab in order if lab in ours_by_label
                     and (planners[ours_by_label[lab]].get("contacts") or {}).get("active")
                     is not None]
    if with_contacts:
        metrics_config = (result.get("config") or {}).get("metrics", {})
        speed = metrics_config.get("active_speed", MetricsConfig().active_speed)
        lines += ["", "Contacts (share of episodes; active: the robot moved toward the person "
                  f"faster than {speed:g} m/s at the contact, passive: stopped or hit from "
                  "behind).",
                  "", "| method | active | passive |", "|---|---|---|"]
        for lab in with_contacts:
            entry = planners[ours_by_label[lab]]
            cells = [_fmt(entry["contacts"][k], entry["ci95"].get(f"{k}_contacts"))
                     for k in ("active", "passive")]
            lines.append(f"| {lab} (ours, n={entry['n_episodes']}) | " + " | ".join(cells) + " |")
    guided = [lab for lab in order if lab in ours_by_label
              and planners[ours_by_label[lab]].get("guidance")]
    if guided:
        lines += ["", "Guidance classes in the closed loop (a replan: a control step while the "
                  "episode runs; differs: share of the replans that follow a class; [95% CI] "
                  "clustered by episode).", "",
                  "| method | " + " | ".join(GUIDANCE_LABELS[k] for k in GUIDANCE_KEYS)
                  + " | replans |", "|---|" + "---|" * (len(GUIDANCE_KEYS) + 1)]
        for lab in guided:
            guide = planners[ours_by_label[lab]]["guidance"]
            cells = [_fmt(guide[k], guide["ci95"].get(k)) for k in GUIDANCE_KEYS]
            lines.append(f"| {lab} (ours, n={guide['n_episodes']}) | " + " | ".join(cells)
                         + f" | {guide['n_replans']} |")
    paired = result.get("paired") or {}
    if paired.get("outcomes"):
        target = label(paired["target"])
        lines += ["", f"Paired success on the same scenarios ({target} against each planner; "
                  "McNemar's exact test on the episodes where only one succeeds).", "",
                  f"| against | both succeed | only {target} | only the other | neither | p |",
                  "|---|---|---|---|---|---|"]
        for name, row in paired["outcomes"].items():
            lines.append(f"| {label(name)} | {row['both']} | {row['only_' + paired['target']]}"
                         f" | {row['only_other']} | {row['neither']} | {row['mcnemar_p']:.3g} |")
    text = "\n".join(lines) + "\n"
    if path is not None:
        atomic.write_text(path, text)
    return text
