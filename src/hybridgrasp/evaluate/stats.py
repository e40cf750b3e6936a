"""Pure statistics of the evaluation table: mean and spread over seeds, Wilson intervals."""

from __future__ import annotations

import math

import numpy as np


def mean_std(rates: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation over seeds, as the paper's Table 1 reports them."""
    a = np.asarray(rates, dtype=np.float64)
    return float(a.mean()), float(a.std())


def wilson(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate."""
    if trials == 0:
        return (math.nan, math.nan)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (centre - half, centre + half)


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: under 'no difference' each discordant pair is a fair coin."""
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)
