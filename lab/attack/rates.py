"""Failure rates with exact intervals, counts per pattern, attack against i.i.d."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shine_lab.attack.config import PATTERNS, SIDES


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
    the i.i.d. point rate, or against 1 failure when it found none)."""
    out = {}
    for i, p in enumerate(PATTERNS):
        ka, ki = int(np.sum(attack_found["pattern"] == i)), int(np.sum(iid_found["pattern"] == i))
        ra, ri = rate(ka, attack_evals), rate(ki, iid_evals)
        ratio = ra["per_1000"] / ri["per_1000"] if ki > 0 else (math.inf if ka > 0 else math.nan)
        floor = 1000.0 * max(ki, 1) / iid_evals if iid_evals > 0 else math.nan
        out[p] = {"attack": ra, "iid": ri, "ratio": ratio,
                  "meets_point": bool(ka > 0 and ratio >= factor),
                  "meets_conservative": bool(ra["per_1000_interval"][0] >= factor * floor)}
    return out


def _binomial_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k) for X ~ Binomial(n, p) (exact sum of the pmf in log space)."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    if p <= 0.0:
        return 1.0
    if p >= 1.0:
        return 0.0
    i = np.arange(k + 1, dtype=np.float64)
    log_choose = np.concatenate([[0.0], np.cumsum(np.log((n - i[1:] + 1) / i[1:]))])
    return float(np.sum(np.exp(log_choose + i * math.log(p) + (n - i) * math.log1p(-p))))


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial proportion k / n (bisection on the
    binomial tails, 1e-12 in p)."""
    k, n = int(k), int(n)
    if n <= 0:
        return math.nan, math.nan
    alpha = 1.0 - level

    def solve(f):  # f increasing in p: the p with f(p) = 0
        lo, hi = 0.0, 1.0
        while hi - lo > 1e-12:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
        return 0.5 * (lo + hi)

    lower = 0.0 if k == 0 else solve(lambda p: (1.0 - _binomial_cdf(k - 1, n, p)) - alpha / 2)
    upper = 1.0 if k == n else solve(lambda p: alpha / 2 - _binomial_cdf(k, n, p))
    return lower, upper


def fisher_exact(a: int, b: int, c: int, d: int) -> dict[str, float]:
    """Fisher's exact test of the 2x2 table [[a, b], [c, d]] (rows: arms; columns: failures,
    non-failures): {"p_two_sided" (tables no more probable than the observed one, relative
    tolerance 1e-7, as scipy), "p_greater" (P(X >= a): row 1's odds are larger),
    "odds_ratio" (a d / (b c))}."""
    a, b, c, d = (int(x) for x in (a, b, c, d))
    r1, r2, c1 = a + b, c + d, a + c
    lo, hi = max(0, c1 - r2), min(r1, c1)
    x = np.arange(lo, hi + 1)
    lg = lambda m: np.array([math.lgamma(v + 1.0) for v in np.atleast_1d(m)])
    log_p = -lg(x) - lg(r1 - x) - lg(c1 - x) - lg(r2 - c1 + x)
    log_p += (math.lgamma(r1 + 1) + math.lgamma(r2 + 1) + math.lgamma(c1 + 1)
              + math.lgamma(r1 + r2 - c1 + 1) - math.lgamma(r1 + r2 + 1))
    pmf = np.exp(log_p)
    observed = pmf[a - lo]
    two = float(min(1.0, np.sum(pmf[pmf <= observed * (1 + 1e-7)])))
    greater = float(min(1.0, np.sum(pmf[x >= a])))
    odds = (a * d / (b * c)) if b * c > 0 else (math.inf if a * d > 0 else math.nan)
    return {"p_two_sided": two, "p_greater": greater, "odds_ratio": float(odds)}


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
    return out
