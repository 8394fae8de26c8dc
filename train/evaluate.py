"""Table I: accuracy of homology-class prediction, leave-one-out over the five ETH/UCY scenes.

For each test scene: every full-window problem (8 history, 12 future observations) gets one
candidate set from the guidance planner (fixed key; generator "ours" or "reference",
shine_train.candidates.CandidateConfig); problems with more than one valid class are counted,
the same
problems for every row. Each cost (J_len, J_acc, J_mix and the network J_theta of the fold that
never saw the scene) picks its lowest-cost candidate on the same candidate sets (exact ties: the
first index); the pick is correct when its label is the lowest among the candidates (the human's
own class when the planner found it, as it does for nearly all problems; `human_class_found`
reports how often).

Extra rows (not in the paper):
- H0_rule: the candidate whose H is 0 for every present pedestrian (the straight line's class)
  where there is one, else the shortest (`h0_rule_pick`).
- fewest_flips: the candidate with the fewest present pedestrians passed on a non-zero side of
  its H (`flips`), ties to the shortest (`fewest_flips_pick`).
- J_theta_len_errors: J_theta on J_len's errors, the problems where the shortest candidate is not
  the human's class (J_len scores 0 there by definition); with its 95 % Wilson interval and
  n_len_errors. (Files written before the rename call these "hard": `upgrade` reads them.)
- confusion_len_errors: on J_len's errors, the human's H pattern ("H = 0", "one flip": one
  present pedestrian with H != 0, "more") against the pattern of the network's pick and of the
  shortest.
- len_errors_subset (with len_errors_subset=N): every row again on up to N random J_len errors.
- selectors: J_theta beside the rules (SELECTORS), on every counted problem ("all") and on those
  where the human's class is not H = 0 ("not_h0", n_not_h0 of them): each selector's accuracy,
  the share of problems where J_theta picks what the rule picks, and J_theta's paired accuracy
  difference to the rule (Newcombe's paired interval; "tie" when it holds 0). Per scene, and
  in "avg" pooled over the scenes (counts summed).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from shine_jax import atomic, checkpoint, selectors
from shine_jax.selectors import flips
from shine_sim.evaluation import stats
from shine_train import candidates as cand
from shine_train import eth_ucy, fit

PAPER = {
    "eth": {"J_len": 0.770, "J_acc": 0.623, "J_mix": 0.730, "J_theta": 0.984},
    "hotel": {"J_len": 0.808, "J_acc": 0.617, "J_mix": 0.797, "J_theta": 0.951},
    "univ": {"J_len": 0.730, "J_acc": 0.625, "J_mix": 0.729, "J_theta": 0.942},
    "zara1": {"J_len": 0.786, "J_acc": 0.516, "J_mix": 0.779, "J_theta": 0.955},
    "zara2": {"J_len": 0.767, "J_acc": 0.645, "J_mix": 0.758, "J_theta": 0.925},
    "avg": {"J_len": 0.772, "J_acc": 0.605, "J_mix": 0.759, "J_theta": 0.951},
}
COSTS = ("J_len", "J_acc", "J_mix", "J_theta")
#: Rows of table1.json per scene, besides "n_len_errors", "n_not_h0" and "n" (a public contract).
ROWS = (*COSTS, "H0_rule", "fewest_flips", "J_theta_len_errors")
#: The selectors J_theta is set beside: the rules it must beat, then the paper's heuristics.
RULES = ("H0_rule", "fewest_flips", "J_len", "J_acc", "J_mix")
SELECTORS = ("J_theta", *RULES)
#: Keys of files written before J_len's errors were named for what they are ("hard").
LEGACY_KEYS = {"J_theta_hard": "J_theta_len_errors", "J_theta_hard_ci": "J_theta_len_errors_ci",
               "J_theta_hard_pooled": "J_theta_len_errors_pooled",
               "J_theta_hard_picked_shortest": "J_theta_len_errors_picked_shortest",
               "n_hard": "n_len_errors", "confusion_hard": "confusion_len_errors",
               "hard_subset": "len_errors_subset"}
#: H patterns of a class against the straight line's: how many present pedestrians have H != 0.
PATTERNS = ("H = 0", "one flip", "more")
_NOT_H0 = 1e6  # m added to the length of candidates that are not the H = 0 class


def wilson(k: int, n: int) -> list[float] | None:
    """95 % Wilson score interval [lo, hi] of the rate k / n (shine_sim.evaluation.stats); None when
    n = 0 (JSON-able)."""
    return list(stats.wilson_interval(k, n)) if n > 0 else None


def h_pattern(h: np.ndarray, neighbour_mask: np.ndarray) -> np.ndarray:
    """Pattern index (...) into PATTERNS of H vectors h (..., M) with present pedestrians
    neighbour_mask (broadcastable to h): 0 all H = 0, 1 one H != 0, 2 more."""
    return np.minimum(np.asarray(flips(h, neighbour_mask)), 2)


def cost_pick(cost: jax.Array, valid: jax.Array) -> jax.Array:
    """The lowest-cost valid candidate () int of one problem: cost (K,), valid (K,) bool
    (ties: the first index; no valid candidate: 0). vmap over problems."""
    return selectors.argmin_valid(cost, valid)


def h0_rule_pick(h: jax.Array, valid: jax.Array, length: jax.Array,
                 neighbour_mask: jax.Array) -> jax.Array:
    """H0_rule's pick () int of one problem (shine_jax.selectors "H0_rule"): the shortest valid
    candidate whose H is 0 for every present pedestrian where there is one, else the shortest.
    h (K, M), valid (K,) bool, length (K,) m, neighbour_mask (M,) bool. vmap over problems."""
    return selectors.choose("H0_rule", valid=valid, lengths=length, accelerations=None, h=h,
                            present=neighbour_mask)


def fewest_flips_pick(h: jax.Array, valid: jax.Array, length: jax.Array,
                      neighbour_mask: jax.Array) -> jax.Array:
    """fewest_flips's pick () int of one problem (shine_jax.selectors "fewest_flips"): the
    valid candidates passing the fewest present pedestrians on a non-zero side, the shortest of
    them. Shapes as h0_rule_pick; vmap over problems."""
    return selectors.choose("fewest_flips", valid=valid, lengths=length, accelerations=None,
                            h=h, present=neighbour_mask)


def pick_correct(pick, labels, valid):
    """Whether each pick (B,) int has the lowest label of its problem's valid candidates:
    labels (B, K), valid (B, K) -> (B,) bool (numpy)."""
    labels, valid = np.asarray(labels), np.asarray(valid)
    best = np.min(np.where(valid, labels, np.inf), -1)
    return np.take_along_axis(labels, np.asarray(pick)[:, None], -1)[:, 0] <= best + 1e-6


def picks(c: cand.Candidates, neighbour_mask: np.ndarray, theta: np.ndarray) -> dict:
    """Every selector's pick (B,) int (SELECTORS) on candidate sets c (B problems, K slots) with
    neighbour_mask (B, M) and the network's costs theta (B, K)."""
    costs = {"J_len": c.length, "J_acc": c.acceleration, "J_mix": c.length + c.acceleration,
             "J_theta": theta}
    out = {k: np.asarray(jax.vmap(cost_pick)(jnp.asarray(v), c.valid)) for k, v in costs.items()}
    args = (c.h, c.valid, c.length, neighbour_mask)
    out["H0_rule"] = np.asarray(jax.vmap(h0_rule_pick)(*args))
    out["fewest_flips"] = np.asarray(jax.vmap(fewest_flips_pick)(*args))
    return {k: out[k] for k in SELECTORS}


def h0_rule_cost(c: cand.Candidates, neighbour_mask: np.ndarray) -> np.ndarray:
    """H0_rule as a cost (B, K): J_len, plus _NOT_H0 for candidates not in the H = 0 class (so
    the H = 0 candidate wins where there is one, the shortest otherwise). neighbour_mask (B, M).
    Table I uses h0_rule_pick (the same picks)."""
    h0 = h_pattern(c.h, neighbour_mask[:, None, :]) == 0
    return c.length + np.where(h0, 0.0, _NOT_H0)


def _rate(k: int, n: int) -> dict:
    return {"k": int(k), "n": int(n), "rate": k / n if n else None, "ci": wilson(k, n)}


def paired(both: int, only_theta: int, only_rule: int, neither: int) -> dict:
    """J_theta's accuracy minus a rule's on the same problems, from the paired counts (both
    right, only J_theta, only the rule, neither): the difference with Newcombe's paired 95 %
    interval (stats.paired_difference_interval, from the two Wilson intervals), McNemar's exact
    p, and the verdict: "tie" when the interval holds 0 (or there are no problems), else
    "J_theta" or "rule" for the better one."""
    n = both + only_theta + only_rule + neither
    d, (lo, hi) = stats.paired_difference_interval(both, only_theta, only_rule, neither)
    verdict = "tie" if n == 0 or lo <= 0 <= hi else ("J_theta" if lo > 0 else "rule")
    return {"both": int(both), "only_J_theta": int(only_theta), "only_rule": int(only_rule),
            "neither": int(neither), "n": int(n), "difference": None if n == 0 else float(d),
            "interval": None if n == 0 else [float(lo), float(hi)],
            "mcnemar_p": stats.mcnemar_p(only_theta, only_rule), "verdict": verdict}


def _paired_counts(a: np.ndarray, b: np.ndarray) -> tuple[int, int, int, int]:
    return (int((a & b).sum()), int((a & ~b).sum()), int((~a & b).sum()),
            int((~a & ~b).sum()))


def selector_rows(correct: dict, pick: dict, subset: np.ndarray) -> dict:
    """J_theta beside the rules on the problems in subset (B,) bool: {"n", "accuracy":
    {selector: {k, n, rate, ci}}, "agreement": {rule: share of problems where J_theta's pick is
    the rule's, as a rate}, "paired": {rule: paired(...)}}. correct, pick: {selector: (B,)}."""
    n = int(subset.sum())
    theta = correct["J_theta"][subset]
    return {"n": n,
            "accuracy": {k: _rate(int(correct[k][subset].sum()), n) for k in SELECTORS},
            "agreement": {k: _rate(int((pick["J_theta"] == pick[k])[subset].sum()), n)
                          for k in RULES},
            "paired": {k: paired(*_paired_counts(theta, correct[k][subset])) for k in RULES}}


def pool_selectors(blocks: list[dict]) -> dict:
    """selector_rows of several scenes pooled: counts summed, rates and intervals recomputed."""
    n = sum(b["n"] for b in blocks)

    def total(rule, key):
        return sum(b["paired"][rule][key] for b in blocks)

    return {"n": n,
            "accuracy": {k: _rate(sum(b["accuracy"][k]["k"] for b in blocks), n)
                         for k in SELECTORS},
            "agreement": {k: _rate(sum(b["agreement"][k]["k"] for b in blocks), n)
                          for k in RULES},
            "paired": {k: paired(*(total(k, key) for key in
                                   ("both", "only_J_theta", "only_rule", "neither")))
                       for k in RULES}}


def upgrade(result: dict) -> dict:
    """A Table I result with the keys of files written before the rename (LEGACY_KEYS, "hard")
    under their current names; a current result comes back unchanged (a copy)."""
    def rename(row):
        if not isinstance(row, dict):
            return row
        return {LEGACY_KEYS.get(k, k): rename(v) if LEGACY_KEYS.get(k) == "len_errors_subset"
                else v for k, v in row.items()}
    return {k: rename(v) if k in (*eth_ucy.SCENES, "avg") else v for k, v in result.items()}


def _confusion(rows: np.ndarray, cols: np.ndarray) -> list[list[int]]:
    out = np.zeros((len(PATTERNS), len(PATTERNS)), np.int64)
    np.add.at(out, (rows, cols), 1)
    return out.tolist()


def score(c: cand.Candidates, neighbour_mask: np.ndarray, theta: np.ndarray, *,
          len_errors_subset: int | None = None, seed: int = 0) -> dict:
    """Table I rows of one scene from its candidate sets c (B problems, K slots), neighbour_mask
    (B, M) and the network's costs theta (B, K).

    Returns {J_len, J_acc, J_mix, J_theta, H0_rule, fewest_flips: accuracy over the n counted
    problems (more than one valid class), J_theta_len_errors (None when n_len_errors = 0),
    J_theta_len_errors_ci, n_len_errors, n_not_h0, n, confusion_len_errors,
    J_theta_len_errors_picked_shortest, selectors: {"all", "not_h0"} (selector_rows)}, plus
    "len_errors_subset" (the same rows on up to len_errors_subset random J_len errors, drawn with
    seed) when len_errors_subset is given.
    """
    pick = picks(c, neighbour_mask, theta)
    correct = {name: pick_correct(i, c.labels, c.valid) for name, i in pick.items()}
    counted = c.valid.sum(-1) > 1
    len_errors = counted & ~correct["J_len"]
    human = h_pattern(c.human_h, neighbour_mask)
    picked = {name: h_pattern(np.take_along_axis(c.h, pick[name][:, None, None], 1)[:, 0],
                              neighbour_mask) for name in ("J_len", "J_theta")}
    same_pick = pick["J_theta"] == pick["J_len"]

    def rows(counted, len_errors) -> dict:
        n, n_err = int(counted.sum()), int(len_errors.sum())
        out = {name: float(correct[name][counted].mean()) if n else None
               for name in (*COSTS, "H0_rule", "fewest_flips")}
        k = int(correct["J_theta"][len_errors].sum())
        not_h0 = counted & (human != 0)
        out.update({
            "J_theta_len_errors": k / n_err if n_err else None,
            "J_theta_len_errors_ci": wilson(k, n_err),
            "n_len_errors": n_err, "n_not_h0": int(not_h0.sum()), "n": n,
            "J_theta_len_errors_picked_shortest":
                float(same_pick[len_errors].mean()) if n_err else None,
            "confusion_len_errors": {
                "rows": "human", "labels": list(PATTERNS),
                "network": _confusion(human[len_errors], picked["J_theta"][len_errors]),
                "shortest": _confusion(human[len_errors], picked["J_len"][len_errors])},
            "selectors": {"all": selector_rows(correct, pick, counted),
                          "not_h0": selector_rows(correct, pick, not_h0)},
        })
        return out

    out = rows(counted, len_errors)
    if len_errors_subset is not None:
        pool = np.flatnonzero(len_errors)
        chosen = np.random.default_rng(seed).choice(pool, min(len_errors_subset, len(pool)),
                                                    replace=False)
        sub = np.zeros_like(len_errors)
        sub[chosen] = True
        out["len_errors_subset"] = rows(sub, sub)
    return out


def evaluate_scene(scene: str, params, net_config, *, data_dir=None,
                   max_samples: int | None = None, seed: int = 0,
                   candidates: cand.CandidateConfig | None = None, guidance_config=None,
                   progress: bool = False, chunk: int | None = None,
                   buckets: tuple[int, ...] | None = None,
                   len_errors_subset: int | None = None) -> dict:
    """One Table I column (see score) plus n_samples (= n), n_problems, human_class_found and
    seconds. candidates: the generator (default ours); guidance_config: its guidance config
    (default candidates.guidance()). chunk / buckets: candidate batch shape (default: 256
    problems per call and cand.BUCKETS; 64 and a single shape for runs of at most 256 problems)."""
    t0 = time.time()
    split = eth_ucy.leave_one_out(scene)
    p = fit.load_problems(split.test, data_dir, max_samples, seed)
    small = len(p) <= 256  # small runs: one compiled shape instead of one per bucket
    chunk = chunk or (64 if small else 256)
    buckets = buckets if buckets is not None else (() if small else cand.BUCKETS)
    c = cand.generate(jax.random.PRNGKey(seed), p, guidance_config, candidates=candidates,
                      chunk=chunk, progress=progress, buckets=buckets)
    theta = fit.predict(params, p, c, net_config)
    row = score(c, p.neighbour_mask, theta, len_errors_subset=len_errors_subset, seed=seed)
    best = np.min(np.where(c.valid, c.labels, np.inf), -1)
    row["n_samples"] = row["n"]
    row["n_problems"] = len(p)
    row["human_class_found"] = float(np.mean(best[c.valid.any(-1)] == 0)) if len(p) else 0.0
    row["seconds"] = round(time.time() - t0, 1)
    return row


def _average(rows: list[dict]) -> dict:
    """Mean of each row over scenes (skipping None), n, n_len_errors and n_not_h0 summed,
    J_theta_len_errors and the selectors pooled."""
    out = {}
    for name in ROWS:
        vals = [r[name] for r in rows if r.get(name) is not None]
        out[name] = float(np.mean(vals)) if vals else None
    out["n"] = out["n_samples"] = int(sum(r["n"] for r in rows))
    out["n_len_errors"] = n_err = int(sum(r["n_len_errors"] for r in rows))
    out["n_not_h0"] = int(sum(r["n_not_h0"] for r in rows))
    k = int(round(sum((r["J_theta_len_errors"] or 0.0) * r["n_len_errors"] for r in rows)))
    out["J_theta_len_errors_pooled"] = k / n_err if n_err else None
    out["J_theta_len_errors_ci"] = wilson(k, n_err)
    out["selectors"] = {part: pool_selectors([r["selectors"][part] for r in rows])
                        for part in ("all", "not_h0")}
    return out


def scene_keys(result: dict) -> list[str]:
    """The scene columns of a Table I result (and "avg"), in table order."""
    return [k for k in (*eth_ucy.SCENES, "avg") if k in result]


def table(scenes, checkpoints: dict, *, data_dir=None, max_samples=None, seed=0,
          candidates: cand.CandidateConfig | None = None, guidance_config=None,
          len_errors_subset: int | None = None, progress=False, log=print, chunk=None,
          buckets=None) -> dict:
    """{"candidates": generator name, "candidate_config", "weights": {scene: generator that
    trained the fold}, scene: {J_len, ..., n_len_errors, n, selectors, ...}, "avg": {...}}."""
    candidates = candidates or cand.CandidateConfig.ours()
    out = {"candidates": candidates.name, "candidate_config": dataclasses.asdict(candidates),
           "guidance": dataclasses.asdict(guidance_config or candidates.guidance()),
           "weights": {}}
    for scene in scenes:
        params, net_config, meta = checkpoints[scene]
        if meta.get("test_scene") != scene:
            raise ValueError(f"checkpoint for {scene} was trained with test scene "
                             f"{meta.get('test_scene')!r}: not a clean leave-one-out")
        out["weights"][scene] = checkpoint.generator(meta)
        out[scene] = evaluate_scene(scene, params, net_config, data_dir=data_dir,
                                    max_samples=max_samples, seed=seed, candidates=candidates,
                                    guidance_config=guidance_config, progress=progress,
                                    chunk=chunk, buckets=buckets,
                                    len_errors_subset=len_errors_subset)
        log(f"{scene}: " + ", ".join(f"{k} {_fmt(out[scene][k])}" for k in ROWS)
            + f" ({out[scene]['n_len_errors']} J_len errors, {out[scene]['n_not_h0']} not H = 0"
            f" of {out[scene]['n']} counted, "
            f"{out[scene]['seconds']:.0f} s)")
    out["avg"] = _average([out[s] for s in scenes])
    if len_errors_subset is not None:
        out["avg"]["len_errors_subset"] = _average([out[s]["len_errors_subset"]
                                                    for s in scenes])
    return out


def _fmt(x, ci=None, ci_digits: int = 2) -> str:
    if x is None:
        return "-"
    text = f"{x:.3f}"
    return text + (f" [{ci[0]:.{ci_digits}f}, {ci[1]:.{ci_digits}f}]" if ci else "")


def _rows_markdown(columns: dict, paper: bool) -> list[str]:
    lines = ["| row | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for name in ROWS:
        cells = []
        for scene, row in columns.items():
            value = row.get(name)
            if name == "J_theta_len_errors" and scene == "avg":
                value = row.get("J_theta_len_errors_pooled")
            text = _fmt(value, row.get("J_theta_len_errors_ci")
                        if name == "J_theta_len_errors" else None)
            ref = PAPER.get(scene, {}).get(name) if paper else None
            cells.append(text + (f" ({ref:.3f})" if ref is not None else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for key, label in (("n_len_errors", "n_len_errors"), ("n_not_h0", "n_not_h0"),
                       ("n", "n (counted)")):
        lines.append(f"| {label} | " + " | ".join(str(r.get(key, "-")) for r in columns.values())
                     + " |")
    return lines


def _difference(d: dict, rule: str) -> str:
    if d["difference"] is None:
        return "-"
    text = f"{d['difference']:+.3f}"
    if d["interval"] is not None:
        text += f" [{d['interval'][0]:+.3f}, {d['interval'][1]:+.3f}]"
    return text + {"tie": " tie", "J_theta": " J_theta better"}.get(d["verdict"],
                                                                      f" {rule} better")


def _selectors_markdown(columns: dict, part: str) -> list[str]:
    """One table of selector_rows blocks `part` ("all" or "not_h0") per scene, "avg" pooled."""
    blocks = {("pooled" if k == "avg" else k): r["selectors"][part] for k, r in columns.items()
              if "selectors" in r}
    lines = ["| | " + " | ".join(blocks) + " |", "|---" * (len(blocks) + 1) + "|"]
    for name in SELECTORS:
        lines.append(f"| {name} | " + " | ".join(
            _fmt(b["accuracy"][name]["rate"], b["accuracy"][name]["ci"], 3)
            for b in blocks.values()) + " |")
    for name in RULES:
        lines.append(f"| J_theta - {name} | " + " | ".join(
            _difference(b["paired"][name], name) for b in blocks.values()) + " |")
    for name in RULES:
        lines.append(f"| J_theta picks as {name} | " + " | ".join(
            _fmt(b["agreement"][name]["rate"], b["agreement"][name]["ci"], 3)
            for b in blocks.values()) + " |")
    lines.append("| n | " + " | ".join(str(b["n"]) for b in blocks.values()) + " |")
    return lines


def markdown(result: dict) -> str:
    """Table I as markdown, ours beside the paper's; J_theta beside the rules (all counted
    problems and those where the human's class is not H = 0); the J_len-errors subset and, where
    J_theta_len_errors is below 0.5, the confusion of H patterns on J_len's errors. Reads results
    written before the rename too (upgrade)."""
    result = upgrade(result)
    keys = scene_keys(result)
    columns = {k: result[k] for k in keys}
    weights = sorted(set(result.get("weights", {}).values())) or ["?"]
    lines = [f"Candidates: {result.get('candidates', 'ours')} (docs/reference_quirks.md); "
             f"J_theta: folds trained on {', '.join(weights)} candidates.", ""]
    lines += _rows_markdown(columns, paper=True)
    lines += ["", "Ours, the paper's value in parentheses. Every row counts the same problems "
              "(more than one class). H0_rule: the H = 0 class where present, else the shortest. "
              "fewest_flips: the class passing the fewest present pedestrians on a non-zero side, "
              "ties to the shortest. J_theta_len_errors: J_theta on J_len's errors (the shortest "
              "candidate is not the human's class, so J_len scores 0 there), 95 % Wilson "
              "interval; avg: pooled over scenes. n_not_h0: problems where the human's class is "
              "not H = 0."]
    for part, title in (("all", "every counted problem"),
                        ("not_h0", "the problems where the human's class is not H = 0")):
        if any("selectors" in r for r in columns.values()):
            lines += ["", f"J_theta beside the rules, on {title}: accuracy [95 % Wilson]; "
                      "J_theta's paired accuracy difference to each rule [Newcombe's paired 95 "
                      "% interval], a tie where the interval holds 0; the share of problems "
                      "where J_theta picks the rule's candidate [95 % Wilson]. pooled: counts "
                      "summed over the scenes.", ""]
            lines += _selectors_markdown(columns, part)
    subsets = {k: r["len_errors_subset"] for k, r in columns.items()
               if "len_errors_subset" in r}
    if subsets:
        lines += ["", "J_len-errors subset: the same rows on up to the requested number of random "
                  "problems per scene where the shortest candidate is not the human's class.", ""]
        lines += _rows_markdown(subsets, paper=False)
    low = [k for k in keys if k != "avg" and result[k].get("J_theta_len_errors") is not None
           and result[k]["J_theta_len_errors"] < 0.5]
    for scene in low:
        conf = result[scene]["confusion_len_errors"]
        lines += ["", f"{scene}: J_len's errors (J_theta_len_errors "
                  f"{_fmt(result[scene]['J_theta_len_errors'])}, n_len_errors "
                  f"{result[scene]['n_len_errors']}), the human's H pattern (rows) against the "
                  "network's pick / the shortest candidate's (columns).", "",
                  "| human \\ picked | " + " | ".join(PATTERNS) + " |",
                  "|---" * (len(PATTERNS) + 1) + "|"]
        for i, label in enumerate(PATTERNS):
            cells = [f"{conf['network'][i][j]} / {conf['shortest'][i][j]}"
                     for j in range(len(PATTERNS))]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write(result: dict, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    js, md = out_dir / "table1.json", out_dir / "table1.md"
    atomic.write_text(js, json.dumps(result, indent=2) + "\n")
    atomic.write_text(md, "# Table I: homology-class prediction accuracy\n\n" + markdown(result))
    return js, md


def load_checkpoints(scenes, checkpoint_dir=None, *, weights: str | None = None) -> dict:
    """Fold checkpoints: from checkpoint_dir/<scene>.msgpack, else the shipped ones trained on
    the candidates of generator `weights` ("ours" or "reference"; None: "ours")."""
    out = {}
    for scene in scenes:
        if checkpoint_dir:
            out[scene] = checkpoint.load(Path(checkpoint_dir) / f"{scene}.msgpack")
        else:
            out[scene] = checkpoint.load_shipped(scene, weights or "ours")
    return out


def shipped_weights_for(scenes, candidates: str, log=None) -> str:
    """The shipped weight set to evaluate generator `candidates` with: its own where every fold
    is shipped, else "ours" (noted through log, default stderr)."""
    if candidates == "ours" or all(checkpoint.shipped_path(s, candidates).is_file()
                                   for s in scenes):
        return candidates
    note = log or (lambda text: print(text, file=sys.stderr))
    note(f"note: no shipped {candidates}-candidate weights yet; J_theta uses the shipped 'ours' "
         "folds")
    return "ours"
