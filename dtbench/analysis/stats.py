"""Confidence intervals used by sweeps and reports."""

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
