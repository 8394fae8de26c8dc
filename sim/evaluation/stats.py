"""Interval estimates and a paired test for benchmark rates and means (numpy and math only).

- `wilson_interval`: the Wilson score interval of a binomial rate k / n.
- `mean_interval`: the Student t interval of a mean, mean +- t_{level, n-1} s / sqrt(n).
- `ratio_interval`: a ratio pooled over clusters (e.g. replans pooled over episodes) with the
  ratio estimator's linearised (cluster-robust) standard error.
- `t_quantile`: the Student t quantile (exact for df <= 2, else a Cornish-Fisher expansion,
  error < 4e-3).
- `mcnemar_p`, `paired_outcomes`: McNemar's exact test of paired successes (the same
  scenarios run by two planners).
- `paired_difference_interval`: the difference of two rates on the same items with Newcombe's
  square-and-add interval from the two Wilson intervals.
- `clopper_pearson`, `fisher_exact`: the exact interval of a binomial rate, and Fisher's exact
  test of two independent rates (a 2x2 table).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping
from fractions import Fraction
from typing import Any

import numpy as np


def t_quantile(p: float, df: int) -> float:
    """Student t quantile (exact for df <= 2, Cornish-Fisher expansion otherwise)."""
    if df < 1:
        raise ValueError("df must be >= 1")
    if df == 1:
        return math.tan(math.pi * (p - 0.5))
    if df == 2:
        return (2 * p - 1) / math.sqrt(2 * p * (1 - p))
    z = statistics.NormalDist().inv_cdf(p)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / df + g2 / df**2 + g3 / df**3 + g4 / df**4


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate k / n (NaNs when n = 0)."""
    if n <= 0:
        return (math.nan, math.nan)
    z = statistics.NormalDist().inv_cdf(0.5 + level / 2)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k <= 0 else max(0.0, centre - half)
    hi = 1.0 if k >= n else min(1.0, centre + half)
    return (lo, hi)


def mean_interval(x: np.ndarray, level: float = 0.95) -> tuple[float, tuple[float, float]]:
    """(mean, Student t interval) of samples x (NaN mean when empty, NaN interval when n < 2)."""
    x = np.asarray(x, np.float64)
    n = x.size
    if n == 0:
        return math.nan, (math.nan, math.nan)
    mean = float(np.mean(x))
    if n < 2:
        return mean, (math.nan, math.nan)
    half = t_quantile(0.5 + level / 2, n - 1) * float(np.std(x, ddof=1)) / math.sqrt(n)
    return mean, (mean - half, mean + half)


def ratio_interval(num: np.ndarray, den: np.ndarray, level: float = 0.95
                   ) -> tuple[float, tuple[float, float]]:
    """(sum num / sum den, interval) of a ratio pooled over E clusters (episodes): num, den (E,).

    The interval is R +- t_{level, E-1} se with the linearised (cluster-robust) standard error
    se = sqrt(sum_e (num_e - R den_e)^2 / (E (E - 1))) / mean(den). NaN value when sum den = 0,
    NaN interval when E < 2.
    """
    num, den = np.asarray(num, np.float64).reshape(-1), np.asarray(den, np.float64).reshape(-1)
    n, total = num.size, float(np.sum(den))
    if n == 0 or total <= 0:
        return math.nan, (math.nan, math.nan)
    ratio = float(np.sum(num)) / total
    if n < 2:
        return ratio, (math.nan, math.nan)
    se = math.sqrt(float(np.sum((num - ratio * den) ** 2)) / (n * (n - 1))) / (total / n)
    half = t_quantile(0.5 + level / 2, n - 1) * se
    return ratio, (ratio - half, ratio + half)


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of b vs c discordant pairs (binomial, p = 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    # exact integer arithmetic: 2.0 ** n overflows a float beyond n = 1023 discordant pairs
    tail = Fraction(sum(math.comb(n, i) for i in range(min(b, c) + 1)), 1 << n)
    return min(1.0, float(2 * tail))


def paired_difference_interval(both: int, only_a: int, only_b: int, neither: int,
                               level: float = 0.95) -> tuple[float, tuple[float, float]]:
    """(p_a - p_b, interval) of two success rates measured on the same n items, from the counts
    of items both succeed on, only a, only b and neither.

    Newcombe's (1998) method 10: the Wilson intervals [l, u] of p_a and p_b combined square and
    add, with the continuity-corrected correlation phi of the paired table, e.g. the lower end
    d - sqrt((p_a - l_a)^2 - 2 phi (p_a - l_a)(u_b - p_b) + (u_b - p_b)^2). It stays inside
    [-1, 1] and behaves at rates near 0 or 1 where a t interval over the items does not. NaNs
    when n = 0.
    """
    n = both + only_a + only_b + neither
    if n <= 0:
        return math.nan, (math.nan, math.nan)
    ka, kb = both + only_a, both + only_b
    pa, pb = ka / n, kb / n
    la, ua = wilson_interval(ka, n, level)
    lb, ub = wilson_interval(kb, n, level)
    cross = both * neither - only_a * only_b
    c = cross - n / 2 if cross > n / 2 else (cross if cross < 0 else 0)
    margins = ka * (n - ka) * kb * (n - kb)  # exact integers: no overflow
    phi = c / math.sqrt(margins) if margins > 0 else 0.0
    d = pa - pb
    lo = d - math.sqrt(max(0.0, (pa - la) ** 2 - 2 * phi * (pa - la) * (ub - pb) + (ub - pb) ** 2))
    hi = d + math.sqrt(max(0.0, (ua - pa) ** 2 - 2 * phi * (ua - pa) * (pb - lb) + (pb - lb) ** 2))
    return d, (max(-1.0, lo), min(1.0, hi))


def paired_counts(a, b) -> tuple[int, int, int, int]:
    """(both, only a, only b, neither) of two boolean outcome arrays over the same items."""
    a, b = np.asarray(a, bool).reshape(-1), np.asarray(b, bool).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired counts need the same items: {a.size} against {b.size}")
    return (int(np.sum(a & b)), int(np.sum(a & ~b)), int(np.sum(~a & b)),
            int(np.sum(~a & ~b)))


def paired_comparison(a, b, level: float = 0.95) -> dict[str, Any]:
    """Rate a minus rate b on the same items: {"both", "only_a", "only_b", "neither",
    "difference", "ci" (Newcombe's paired interval, paired_difference_interval), "mcnemar_p"
    (exact, two-sided), "tie" (the interval holds 0)}."""
    both, only_a, only_b, neither = paired_counts(a, b)
    d, (lo, hi) = paired_difference_interval(both, only_a, only_b, neither, level)
    return {"both": both, "only_a": only_a, "only_b": only_b, "neither": neither,
            "difference": d, "ci": [lo, hi], "mcnemar_p": mcnemar_p(only_a, only_b),
            "tie": bool(lo <= 0.0 <= hi)}


def paired_outcomes(per_episode: Mapping[str, Mapping[str, Any]],
                    target: str) -> dict[str, dict[str, Any]]:
    """Success of `target` against each other planner on the same episodes (paired).

    per_episode: {planner: dict of (E,) arrays (EPISODE_KEYS)}, every planner on the same E
    scenarios in the same order. Returns {other: {"both", "only_<target>", "only_other",
    "neither" (episode counts), "mcnemar_p" (exact, two-sided, on the discordant pairs)}}; {} if
    the target is missing. Pairing removes the scenario-to-scenario variance that the unpaired
    Wilson intervals of the success rates carry.
    """
    if target not in per_episode:
        return {}
    a = np.asarray(per_episode[target]["success"], bool).reshape(-1)
    out = {}
    for name, ep in per_episode.items():
        if name == target:
            continue
        b = np.asarray(ep["success"], bool).reshape(-1)
        if b.shape != a.shape:
            raise ValueError(f"paired outcomes need the same episodes: {target} has {a.size}, "
                             f"{name} has {b.size}")
        both, only_a, only_b, neither = paired_counts(a, b)
        out[name] = {"both": both, f"only_{target}": only_a, "only_other": only_b,
                     "neither": neither, "mcnemar_p": mcnemar_p(only_a, only_b)}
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


def rate_ratio_interval(k1: int, n1: float, k2: int, n2: float, level: float = 0.95
                        ) -> tuple[float, tuple[float, float]]:
    """(ratio, interval) of two event rates k1 / n1 over k2 / n2 (events per trial): the
    exact conditional interval for rare events (Poisson counts; given k1 + k2, k1 is binomial
    with p = R n1 / (R n1 + n2), whose Clopper-Pearson interval maps to R). Ratio inf where
    k2 = 0 < k1 (upper bound inf), NaN where k1 = k2 = 0 or a count of trials is not
    positive."""
    k1, k2 = int(k1), int(k2)
    if n1 <= 0 or n2 <= 0 or k1 + k2 == 0:
        return math.nan, (math.nan, math.nan)
    ratio = (k1 / n1) / (k2 / n2) if k2 > 0 else math.inf
    lo, hi = clopper_pearson(k1, k1 + k2, level)
    to_ratio = lambda p: (p / (1.0 - p)) * (n2 / n1) if p < 1.0 else math.inf
    return ratio, (to_ratio(lo), to_ratio(hi))
