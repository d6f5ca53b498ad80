"""Aggregates across tasks (datasets) with rliable (Agarwal et al. 2021, "Deep RL at the
Edge of the Statistical Precipice"): IQM, mean, median and optimality gap with stratified
bootstrap CIs, probability of improvement for every pair, and performance profiles.

Scores are (runs × tasks) arrays of normalized scores, one array per model; every model
must have the same tasks and the same number of runs per task.

Point estimates are rliable's metric functions. The intervals are rliable's
`get_interval_estimates` (runs resampled with replacement within each task from numpy's
global generator; 95% percentile intervals) with the resamples drawn at once and each
statistic computed over all of them in one numpy expression, where rliable calls it once
per resample in Python: the same draws in the same order, so the same intervals (tested
against rliable), in a fraction of the time (docs/benchmarks.md, "Report aggregates").
"""

from __future__ import annotations

import numpy as np
import pandas as pd

REPS = 5000
METRICS = ("IQM", "mean", "median", "optimality gap")
GAMMA = 100.0  # the optimality gap counts shortfalls below the expert reference (100)
SIZE = 0.95  # the intervals' coverage


def resamples(xs: tuple[np.ndarray, ...], reps: int) -> list[np.ndarray]:
    """Stratified-bootstrap resamples of each (runs × tasks) array of `xs`, one
    (reps × runs × tasks) array each. The draws are rliable's: its `StratifiedBootstrap` (one
    array) and `StratifiedIndependentBootstrap` (several, each resampled on its own) call
    `np.random.choice(runs, (runs, tasks))` for each array in turn at every resample. Arrays
    of one shape take that stream in one call; others are drawn resample by resample."""
    if len({x.shape for x in xs}) == 1:
        runs, tasks = xs[0].shape
        idx = np.random.choice(runs, (reps, len(xs), runs, tasks), replace=True)
        each = [idx[:, i] for i in range(len(xs))]
    else:
        draws = [[np.random.choice(len(x), x.shape, replace=True) for x in xs] for _ in range(reps)]
        each = [np.stack([d[i] for d in draws]) for i in range(len(xs))]
    return [x[i, np.arange(x.shape[1])] for x, i in zip(xs, each, strict=True)]


def interval(stats: np.ndarray) -> np.ndarray:
    """(2 × …): the 95% percentile interval over the first axis of bootstrap statistics,
    as rliable's default (arch's `conf_int(method="percentile")`, numpy's linear percentile)."""
    a = (1.0 - SIZE) / 2
    return np.percentile(stats, [100 * a, 100 * (1 - a)], axis=0)


def metrics_of(r: np.ndarray) -> np.ndarray:
    """METRICS of each of (reps × runs × tasks) scores, as (reps × 4): rliable's
    aggregate_iqm, aggregate_mean, aggregate_median (of per-task means) and
    aggregate_optimality_gap over the last two axes."""
    from scipy import stats

    flat = r.reshape(len(r), -1)
    return np.stack(
        [
            stats.trim_mean(flat, proportiontocut=0.25, axis=1),
            flat.mean(axis=1),
            np.median(r.mean(axis=1), axis=1),
            GAMMA - np.minimum(flat, GAMMA).mean(axis=1),
        ],
        axis=1,
    )


def aggregate_table(scores: dict[str, np.ndarray], reps: int = REPS, seed: int = 0) -> pd.DataFrame:
    """One row per model and metric: the point estimate and its 95% stratified-bootstrap CI."""
    from rliable import metrics

    np.random.seed(seed)  # rliable draws from numpy's global generator
    rows = []
    for name, x in scores.items():
        runs, tasks = x.shape
        point = (
            metrics.aggregate_iqm(x),
            metrics.aggregate_mean(x),
            metrics.aggregate_median(x),
            metrics.aggregate_optimality_gap(x, gamma=GAMMA),
        )
        ci = interval(metrics_of(resamples((x,), reps)[0]))
        for i, metric in enumerate(METRICS):
            rows.append(
                {
                    "model": name,
                    "metric": metric,
                    "value": float(point[i]),
                    "ci_low": float(ci[0, i]),
                    "ci_high": float(ci[1, i]),
                    "tasks": tasks,
                    "runs_per_task": runs,
                }
            )
    return pd.DataFrame(rows)


def improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """rliable's P(X > Y) (the Mann-Whitney U of each task over its runs, ties counting
    half, averaged over tasks) of each resample: x (reps × n × tasks), y (reps × m × tasks)
    -> (reps,). rliable calls scipy's `mannwhitneyu` per task, ~1 ms a call. Tested equal."""
    gt = (x[:, :, None, :] > y[:, None, :, :]).mean(axis=(1, 2))
    eq = (x[:, :, None, :] == y[:, None, :, :]).mean(axis=(1, 2))
    return np.mean(gt + 0.5 * eq, axis=1)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) of two (runs × tasks) score arrays (rliable's definition, `improvement`)."""
    return float(improvement(x[None], y[None])[0])


def improvement_table(
    scores: dict[str, np.ndarray], reps: int = REPS, seed: int = 0
) -> pd.DataFrame:
    """P(X > Y) for every ordered pair of models, with its 95% stratified-bootstrap CI.
    P(Y > X) = 1 − P(X > Y) exactly (ties count half), on the same resamples, so each
    unordered pair is bootstrapped once and its reverse read off."""
    names = list(scores)
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1 :]]
    if not pairs:
        return pd.DataFrame(columns=["a", "b", "p_improvement", "ci_low", "ci_high"])
    np.random.seed(seed)
    rows = []
    for a, b in pairs:
        p = probability_of_improvement(scores[a], scores[b])
        lo, hi = (float(v) for v in interval(improvement(*resamples((scores[a], scores[b]), reps))))
        rows.append({"a": a, "b": b, "p_improvement": p, "ci_low": lo, "ci_high": hi})
        rows.append({"a": b, "b": a, "p_improvement": 1 - p, "ci_low": 1 - hi, "ci_high": 1 - lo})
    order = {n: i for i, n in enumerate(names)}
    rows.sort(key=lambda r: (order[r["a"]], order[r["b"]]))
    return pd.DataFrame(rows)


def performance_profiles(scores: dict[str, np.ndarray], taus: np.ndarray, reps: int = 2000):
    """rliable's `create_performance_profile` (score distributions: the fraction of all runs
    and tasks scoring above τ, at each τ of `taus`) with its 95% bands: (profiles, cis), dicts
    by model; cis[model] is (2 × len(taus))."""

    def above(flat: np.ndarray) -> np.ndarray:  # (reps × n) -> (reps × len(taus))
        return (flat[:, :, None] > taus[None, None, :]).mean(axis=1)

    dist, cis = {}, {}
    for name, x in scores.items():
        dist[name] = above(x.reshape(1, -1))[0]
        cis[name] = interval(above(resamples((x,), reps)[0].reshape(reps, -1)))
    return dist, cis


def profile_figure(scores: dict[str, np.ndarray], out_dir, reps: int = 2000, seed: int = 0):
    """Performance profiles (fraction of runs scoring above τ) with 95% bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    hi = max(float(np.max(v)) for v in scores.values())
    taus = np.linspace(0.0, max(hi, 1.0) * 1.05, 101)
    np.random.seed(seed)
    dist, cis = performance_profiles(scores, taus, reps)
    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    plot_utils.plot_performance_profiles(
        dist, taus, performance_profile_cis=cis, xlabel=r"normalized score $\tau$", ax=ax
    )
    ax.legend(loc="upper right", fontsize=8)
    paths = [out_dir / "profiles.png", out_dir / "profiles.svg"]
    for p in paths:
        fig.savefig(p, dpi=110)
    plt.close(fig)
    return paths
