"""Confidence intervals used by sweeps, boundaries and reports."""

from __future__ import annotations

import numpy as np

N_RESAMPLES = 10_000


def bootstrap_ci(
    values: np.ndarray, confidence: float = 0.95, seed: int = 0, n_resamples: int = N_RESAMPLES
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean (seeded, so a table reproduces exactly).

    Fewer than two values give (nan, nan): one episode says nothing about spread.
    """
    x = np.asarray(values, np.float64)
    if len(x) < 2:
        return float("nan"), float("nan")
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    from scipy.stats import bootstrap

    res = bootstrap(
        (x,),
        np.mean,
        confidence_level=confidence,
        n_resamples=n_resamples,
        method="percentile",
        rng=np.random.default_rng(seed),
        vectorized=True,
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def seed_stats(values: np.ndarray) -> tuple[float, float, float, float]:
    """Mean, std (ddof 1) and a 95% t-interval across seeds (NaN spread for one seed)."""
    from scipy import stats

    v = np.asarray(values, float)
    m = float(v.mean())
    if len(v) < 2:
        return m, float("nan"), float("nan"), float("nan")
    sd = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(v) - 1) * sd / np.sqrt(len(v)))
    return m, sd, m - half, m + half
