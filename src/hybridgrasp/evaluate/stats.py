"""Pure statistics of the evaluation table: mean and spread over seeds, Wilson intervals."""

from __future__ import annotations

import math

import numpy as np


def mean_std(rates: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation over seeds, as the paper's Table 1 reports them."""
    a = np.asarray(rates, dtype=np.float64)
    return float(a.mean()), float(a.std())


def wilson(successes: int, trials: int) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (scipy's; NaN for no trials)."""
    if trials == 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest

    ci = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return (float(ci.low), float(ci.high))


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: under 'no difference' each discordant pair is a fair coin (scipy's
    exact binomial test of the discordant pairs)."""
    if only_a + only_b == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(only_a, only_a + only_b, 0.5).pvalue)
