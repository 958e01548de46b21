"""Statistics a reviewer trusts: exact (Clopper–Pearson) binomial intervals, via scipy.

The beta quantiles are `scipy.special.betaincinv`, the inverse regularized incomplete beta
function: scipy.stats.beta.ppf's value (equal bits, checked over k, n up to 10^6), without
importing scipy.stats (2 s of every CLI command's start on a small CPU).
"""

from __future__ import annotations

import math

from scipy.special import betaincinv

__all__ = ["clopper_pearson", "rate", "upper_bound", "runs_for_bound"]


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided interval for a binomial proportion with k successes in n trials.

    With k = 0 the lower end is 0 and the upper end is 1 − (α/2)^(1/n) (≈ 3.7/n at 95 %, the
    two-sided form of the "rule of three"); with k = n the upper end is 1.
    """
    if n <= 0:
        return (0.0, 1.0)
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, a / 2))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - a / 2))
    return lo, hi


def rate(k: int, n: int, confidence: float = 0.95) -> dict:
    """{'k', 'n', 'p', 'ci_low', 'ci_high'}; p is NaN when n = 0 (nothing to estimate)."""
    lo, hi = clopper_pearson(k, n, confidence)
    return {"k": int(k), "n": int(n), "p": (k / n) if n else math.nan, "ci_low": lo,
            "ci_high": hi}


def upper_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided exact (Clopper–Pearson) upper confidence bound of a binomial proportion:
    P(p <= bound) >= confidence. With k = 0 it is 1 − (1 − confidence)^(1/n) (the "rule of
    three": ≈ 3/n at 95 %)."""
    if n <= 0:
        return 1.0
    if k >= n:
        return 1.0
    return float(betaincinv(k + 1, n - k, confidence))


def runs_for_bound(p_max: float, confidence: float = 0.95) -> int:
    """Smallest n such that 0 failures in n runs bound p below p_max at `confidence`
    (2995 for p_max = 1e-3 at 95 %): `upper_bound(0, n, confidence) < p_max`, the test the
    sequential rule applies (`claims.decided`), from its closed form's estimate, mended where
    the two round differently (at p_max = 0.5, confidence 0.75 the bound at n = 2 is 0.5
    exactly)."""
    n = max(1, math.ceil(math.log(1 - confidence) / math.log1p(-p_max)))
    while upper_bound(0, n, confidence) >= p_max:
        n += 1
    while n > 1 and upper_bound(0, n - 1, confidence) < p_max:
        n -= 1
    return n
