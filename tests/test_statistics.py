"""Paired comparisons and rliable aggregates on constructed data with known answers."""

import numpy as np
import pandas as pd
import pytest

from dtbench.analysis.aggregate import aggregate_table, improvement_table
from dtbench.analysis.paired import _matrix, difference


def episodes(effect, difficulty, seeds=3, targets=(50.0,), noise=0.5, rng=None, reset0=0):
    rng = rng or np.random.default_rng(0)
    rows = []
    for s in range(seeds):
        for t in targets:
            for r, d in enumerate(difficulty):
                rows.append((s, t, reset0 + r, d + effect + rng.normal(0, noise)))
    return pd.DataFrame(rows, columns=["train_seed", "target", "reset", "value"])


def test_pairing_by_initial_state_changes_the_answer():
    """Starts differ a lot (±30 points), the models by 3: paired on the same starts the
    difference is clear; the same episodes treated as unpaired cannot separate them."""
    rng = np.random.default_rng(1)
    difficulty = rng.normal(0, 30, size=10)
    a = episodes(3.0, difficulty, rng=rng)
    b = episodes(0.0, difficulty, rng=rng)
    paired = difference(a, b)
    assert paired.paired and paired.pairs == 10 and paired.seeds_a == 3
    assert paired.diff == pytest.approx(3.0, abs=0.5)
    assert paired.ci_low > 0 and paired.p < 0.01
    b_other = b.assign(reset=b["reset"] + 100)  # other reset seeds: nothing to pair
    unpaired = difference(a, b_other)
    assert not unpaired.paired and "unpaired" in unpaired.method
    assert unpaired.diff == pytest.approx(paired.diff)
    assert unpaired.ci_low < 0 < unpaired.ci_high and unpaired.p > 0.05


def test_the_pair_matrix_is_pandas_pivot_table():
    """Repeated pairs averaged, a pair a seed lacks NaN, NaN values left out (a seed or a
    pair with nothing else drops out), seeds and (target, reset) pairs sorted."""
    rng = np.random.default_rng(3)
    eps = episodes(0.0, rng.normal(0, 10, 6), seeds=4, targets=(90.0, 30.0, 60.0), rng=rng)
    eps = pd.concat([eps, eps.iloc[:7].assign(value=lambda d: d.value + 5.0)])  # repeats
    eps = eps.drop(index=eps.index[20:23]).sample(frac=1.0, random_state=0)  # missing pairs
    eps.loc[eps.train_seed == 3, "value"] = np.nan  # a seed with no value: gone
    eps.loc[(eps.target == 30.0) & (eps.reset == 2), "value"] = np.nan  # a pair: gone
    wide = eps.pivot_table(index="train_seed", columns=["target", "reset"], values="value")
    m, keys = _matrix(eps)
    assert keys == list(wide.columns) and len(keys) == 3 * 6 - 1 and m.shape == (3, 17)
    np.testing.assert_allclose(m, wide.to_numpy())  # NaN where pandas has NaN
    assert np.isnan(m).sum() > 0


def test_no_difference_covers_zero():
    rng = np.random.default_rng(2)
    d = rng.normal(0, 10, 10)
    res = difference(episodes(0.0, d, rng=rng), episodes(0.0, d, rng=rng))
    assert res.ci_low < 0 < res.ci_high


def test_aggregates_match_rliables_own_functions():
    """Point estimates, intervals, probabilities of improvement and performance profiles are
    rliable's own, from the same seed: the vectorized bootstrap draws what rliable's
    per-resample loop draws, in the same order, models with fewer runs included."""
    from rliable import library as rly
    from rliable import metrics

    from dtbench.analysis.aggregate import METRICS, performance_profiles

    rng = np.random.default_rng(3)
    scores = {
        "dt": rng.uniform(20, 90, (5, 9)),
        "rvs": rng.uniform(0, 120, (3, 9)),  # fewer runs: drawn resample by resample
        "bc": rng.uniform(10, 70, (5, 9)),
    }
    table = aggregate_table(scores, reps=100).set_index(["model", "metric"])

    def fn(x):
        return np.array(
            [
                metrics.aggregate_iqm(x),
                metrics.aggregate_mean(x),
                metrics.aggregate_median(x),
                metrics.aggregate_optimality_gap(x, gamma=100.0),
            ]
        )

    np.random.seed(0)
    point, ci = rly.get_interval_estimates(scores, fn, reps=100)
    for name in scores:
        for i, metric in enumerate(METRICS):
            row = table.loc[(name, metric)]
            assert row["value"] == pytest.approx(point[name][i])
            assert (row["ci_low"], row["ci_high"]) == pytest.approx(tuple(ci[name][:, i]))
            assert row["ci_low"] < row["ci_high"]
    imp = improvement_table(scores, reps=100).set_index(["a", "b"])
    names = list(scores)
    pairs = {
        f"{a}|{b}": (scores[a], scores[b]) for i, a in enumerate(names) for b in names[i + 1 :]
    }
    np.random.seed(0)
    point, ci = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=100)
    for key in pairs:
        a, b = key.split("|")
        lo, hi = np.asarray(ci[key]).ravel()[:2]
        assert imp.loc[(a, b), "p_improvement"] == pytest.approx(float(np.ravel(point[key])[0]))
        assert (imp.loc[(a, b), "ci_low"], imp.loc[(a, b), "ci_high"]) == pytest.approx((lo, hi))
        assert imp.loc[(b, a), "p_improvement"] == pytest.approx(
            1 - imp.loc[(a, b), "p_improvement"]
        )
    taus = np.linspace(0, 130, 41)
    np.random.seed(0)
    dist, bands = performance_profiles(scores, taus, reps=100)
    np.random.seed(0)
    want, want_bands = rly.create_performance_profile(scores, taus, reps=100)
    for name in scores:
        np.testing.assert_allclose(dist[name], want[name])
        np.testing.assert_allclose(bands[name], want_bands[name])


def test_probability_of_improvement_is_rliables_with_ties_and_its_interval_too():
    from rliable import library as rly
    from rliable import metrics

    from dtbench.analysis.aggregate import probability_of_improvement

    rng = np.random.default_rng(5)
    x = rng.integers(0, 6, (5, 4)).astype(float)  # small integers: many ties
    y = rng.integers(0, 6, (3, 4)).astype(float)
    assert probability_of_improvement(x, y) == pytest.approx(
        metrics.probability_of_improvement(x, y)
    )
    scores = {"a": x, "b": y}
    imp = improvement_table(scores, reps=200).set_index(["a", "b"])
    np.random.seed(0)
    _, ci = rly.get_interval_estimates(
        {"a|b": (x, y)}, metrics.probability_of_improvement, reps=200
    )
    lo, hi = np.asarray(ci["a|b"]).ravel()[:2]
    assert imp.loc[("a", "b"), "ci_low"] == pytest.approx(lo)
    assert imp.loc[("a", "b"), "ci_high"] == pytest.approx(hi)
    assert imp.loc[("b", "a"), "ci_low"] == pytest.approx(1 - hi)
