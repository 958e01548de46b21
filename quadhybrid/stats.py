"""Statistics a reviewer trusts: exact (Clopper–Pearson) binomial intervals, via scipy."""

from __future__ import annotations

import math

from scipy.stats import beta

__all__ = ["clopper_pearson", "rate"]


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided interval for a binomial proportion with k successes in n trials.

    With k = 0 the lower end is 0 and the upper end is 1 − (α/2)^(1/n) (≈ 3.7/n at 95 %, the
    two-sided form of the "rule of three"); with k = n the upper end is 1.
    """
    if n <= 0:
        return (0.0, 1.0)
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def rate(k: int, n: int, confidence: float = 0.95) -> dict:
    """{'k', 'n', 'p', 'ci_low', 'ci_high'}; p is NaN when n = 0 (nothing to estimate)."""
    lo, hi = clopper_pearson(k, n, confidence)
    return {"k": int(k), "n": int(n), "p": (k / n) if n else math.nan, "ci_low": lo,
            "ci_high": hi}
