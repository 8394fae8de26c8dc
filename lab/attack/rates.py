"""Failure rates with exact intervals, counts per pattern, attack against i.i.d."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shine_lab.attack.config import PATTERNS, SIDES
from shine_sim.evaluation.stats import clopper_pearson, fisher_exact, rate_ratio_interval

TARGET_FACTOR = 5.0  # the attack's target: >= 5 x the i.i.d. validated failure rate ...
TARGET_P = 0.01  # ... with Fisher's exact p (two-sided) below this ...
TARGET_PATTERNS = 2  # ... in at least this many passing patterns (docs/attack.md)


def rate(k: int, n: float) -> dict[str, Any]:
    """k failures in n evaluations: per 1,000 with the Wilson 95% interval (n rounded)."""
    from shine_sim.evaluation.stats import wilson_interval

    m = max(int(round(n)), 0)
    lo, hi = wilson_interval(int(k), m) if m > 0 else (math.nan, math.nan)
    per = 1000.0 * k / n if n > 0 else math.nan
    return {"failures": int(k), "evaluations": float(n), "per_1000": per,
            "per_1000_interval": [1000.0 * lo, 1000.0 * hi]}


def pattern_counts(pattern: np.ndarray, side: np.ndarray) -> dict[str, Any]:
    """{"approach": {PATTERN: n}, "side": {SIDE: n}, "combined": {"PATTERN/SIDE": n}}."""
    pattern, side = np.asarray(pattern, int), np.asarray(side, int)
    return {"approach": {p: int(np.sum(pattern == i)) for i, p in enumerate(PATTERNS)},
            "side": {s: int(np.sum(side == i)) for i, s in enumerate(SIDES)},
            "combined": {f"{p}/{s}": int(np.sum((pattern == i) & (side == j)))
                         for i, p in enumerate(PATTERNS) for j, s in enumerate(SIDES)
                         if np.any((pattern == i) & (side == j))}}


def distinct(episode, pedestrian, pattern) -> int:
    """Distinct failures: different (episode, colliding pedestrian, pattern) triples."""
    return len(set(zip(np.asarray(episode).tolist(), np.asarray(pedestrian).tolist(),
                       np.asarray(pattern).tolist(), strict=True)))


def compare(attack_found: dict, attack_evals: float, iid_found: dict, iid_evals: float,
            factor: float = 5.0) -> dict[str, Any]:
    """Per pattern: both rates per 1,000, the ratio, and whether the attack's rate is >= factor
    x the i.i.d. one (point estimates; "conservative": the attack's Wilson lower bound against
    the i.i.d. point rate, or against 1 failure when it found none); the rate ratio's exact
    conditional interval and Fisher's exact test of the pattern's counts."""
    out = {}
    for i, p in enumerate(PATTERNS):
        ka, ki = int(np.sum(attack_found["pattern"] == i)), int(np.sum(iid_found["pattern"] == i))
        ra, ri = rate(ka, attack_evals), rate(ki, iid_evals)
        ratio = ra["per_1000"] / ri["per_1000"] if ki > 0 else (math.inf if ka > 0 else math.nan)
        floor = 1000.0 * max(ki, 1) / iid_evals if iid_evals > 0 else math.nan
        na, ni = max(int(round(attack_evals)), 0), max(int(round(iid_evals)), 0)
        out[p] = {"attack": ra, "iid": ri, "ratio": ratio,
                  "ratio_interval": list(rate_ratio_interval(ka, na, ki, ni)[1]),
                  "fisher": fisher_exact(ka, max(na - ka, 0), ki, max(ni - ki, 0)),
                  "meets_point": bool(ka > 0 and ratio >= factor),
                  "meets_conservative": bool(ra["per_1000_interval"][0] >= factor * floor)}
    return out


def arm_summary(k: int, n: float, iid: tuple[int, int] | None = None,
                level: float = 0.95) -> dict[str, Any]:
    """One arm's validated failures k in n evaluations: ``rate``'s fields (Wilson), the exact
    Clopper-Pearson interval per 1,000 and, given the i.i.d. arm's (failures, evaluations),
    Fisher's exact test of this arm against it on the evaluations (n rounded)."""
    out = rate(k, n)
    m = max(int(round(n)), 0)
    lo, hi = clopper_pearson(k, m, level)
    out["per_1000_exact_interval"] = [1000.0 * lo, 1000.0 * hi]
    if iid is not None:
        ki, ni = int(iid[0]), max(int(round(iid[1])), 0)
        test = fisher_exact(int(k), m - int(k), ki, ni - ki)
        ri = ki / ni if ni > 0 else math.nan
        out["fisher_vs_iid"] = test
        out["ratio_vs_iid"] = ((k / m) / ri if ri > 0 else
                               (math.inf if k > 0 else math.nan)) if m > 0 else math.nan
        out["ratio_vs_iid_interval"] = list(rate_ratio_interval(k, m, ki, ni, level)[1])
    return out


def verdict(name: str, arm: dict[str, Any], comparison: dict[str, Any] | None,
            factor: float = TARGET_FACTOR, alpha: float = TARGET_P,
            min_patterns: int = TARGET_PATTERNS) -> dict[str, Any]:
    """The target for a search arm against i.i.d. at equal evaluations: its validated failure
    rate >= factor x the i.i.d. one with Fisher's exact p (two-sided) < alpha, overall and in
    at least min_patterns passing patterns (per pattern: ``compare``'s ratio and Fisher test).
    arm: ``arm_summary`` with the i.i.d. reference; comparison: ``compare``'s. Returns
    {"met", "overall", "patterns_met", "line"} (line: one sentence for the log)."""
    test = arm.get("fisher_vs_iid")
    if test is None or comparison is None:
        return {"met": None, "overall": None, "patterns_met": [],
                "line": f"{name}: no i.i.d. arm to compare with"}
    ratio = arm["ratio_vs_iid"]
    lo, hi = arm.get("ratio_vs_iid_interval", [math.nan, math.nan])
    p = test["p_two_sided"]
    overall = bool(arm["failures"] > 0 and ratio >= factor and p < alpha)
    met_p = [q for q, c in comparison.items()
             if c["attack"]["failures"] > 0 and c["ratio"] >= factor
             and c["fisher"]["p_two_sided"] < alpha]
    met = overall and len(met_p) >= min_patterns
    where = ", ".join(f"{q} {comparison[q]['ratio']:.1f}x "
                      f"p={comparison[q]['fisher']['p_two_sided']:.2g}" for q in met_p) or "none"
    rr = (f"{ratio:.2f}x i.i.d. [95% {lo:.2f}, {hi:.2f}]" if not math.isnan(ratio)
          else "no failure in either arm")
    line = (f"{name}: {arm['failures']} validated failures in {arm['evaluations']:.0f} "
            f"evaluations, {rr}, Fisher p = {p:.3g}; "
            f"target (>= {factor:g}x, p < {alpha:g}, in >= {min_patterns} patterns) "
            f"{'MET' if met else 'not met'}; patterns meeting it: {where}")
    return {"met": met, "overall": overall, "patterns_met": met_p, "line": line}
