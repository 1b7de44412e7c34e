"""The paper's significance test, one home for both tables (CartPole and navigation)."""
from __future__ import annotations

import math
import warnings
from typing import Sequence

import numpy as np


def _welch(a: Sequence[float], b: Sequence[float]):
    """The two samples, NaNs dropped, and scipy's Welch test on them; None with fewer than two
    values in a sample. One constant sample is fine (its variance is exactly 0; for example every
    offline episode timing out at 75 steps), so scipy's "catastrophic cancellation" warning,
    which it raises for any nearly identical data, is silenced in that case only."""
    from scipy import stats

    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    x, y = x[~np.isnan(x)], y[~np.isnan(y)]
    if len(x) < 2 or len(y) < 2:
        return None
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        if np.ptp(x) == 0 or np.ptp(y) == 0:
            warnings.filterwarnings("ignore", message="Precision loss occurred", category=RuntimeWarning)
        return x, y, stats.ttest_ind(x, y, equal_var=False)


def welch_t_test(a: Sequence[float], b: Sequence[float]) -> dict[str, float | None]:
    """Two-tailed Welch t-test (unequal variances) between two samples, NaNs dropped.

    `t` and `p` are None where the test is undefined: fewer than two values in a sample, or both
    samples constant (`_welch`)."""
    w = _welch(a, b)
    if w is None:
        return {"t": None, "p": None}
    res = w[2]
    return {k: (float(v) if math.isfinite(float(v)) else None) for k, v in (("t", res.statistic), ("p", res.pvalue))}


def welch_difference(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> dict[str, object]:
    """`mean(a) - mean(b)` and its Welch confidence interval (Welch-Satterthwaite degrees of
    freedom), NaNs dropped: what "no more than" rests on, where a p-value only says "different".
    None where `welch_t_test` is undefined."""
    w = _welch(a, b)
    if w is None or (np.ptp(w[0]) == 0 and np.ptp(w[1]) == 0):
        return {"diff": None, "ci": None}
    x, y, res = w
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        ci = res.confidence_interval(confidence)
    return {"diff": float(x.mean() - y.mean()), "ci": [float(ci.low), float(ci.high)]}
