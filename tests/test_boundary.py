"""The boundary method on synthetic curves whose answer is known."""

import numpy as np
import pandas as pd
import pytest

from dtbench.analysis.boundary import TOLERANCE, analyze_curve

TARGETS = np.linspace(0, 120, 13)  # normalized = raw with ref_min 0, ref_max 100


def curve(fn, noise=2.0, seeds=3, episodes=5, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(seeds):
        for t in TARGETS:
            for _ in range(episodes):
                rows.append((s, t, fn(t) + rng.normal(0, noise)))
    return pd.DataFrame(rows, columns=["seed", "target", "return"])


def analyze(df, best=100.0, mean=40.0):
    return analyze_curve(
        df, ref_min=0.0, ref_max=100.0, dataset_best=best, dataset_mean=mean, n_boot=100
    )


def test_linear_curve_follows():
    b = analyze(curve(lambda t: 5 + 0.9 * t))
    assert b.classification == "follows" and b.shape == "linear"
    assert b.slope == pytest.approx(0.9, abs=0.05)
    assert b.slope_ci_low < 0.9 < b.slope_ci_high and b.slope_ci_high - b.slope_ci_low < 0.1
    assert b.spearman > 0.95
    assert (b.controllable_low, b.controllable_high) == (0.0, 120.0)
    assert b.g_star is None
    assert b.tracking_error == pytest.approx(np.mean(np.abs(5 - 0.1 * TARGETS)), abs=1.5)


def test_hinge_at_half_saturates_there():
    b = analyze(curve(lambda t: min(t, 60.0)))  # 60 = half of the 120 maximum target
    assert b.classification == "saturates" and b.shape == "hinge"
    assert b.g_star == pytest.approx(60, abs=3)
    assert b.g_star_ci_low <= 60 <= b.g_star_ci_high
    assert b.g_star_ci_high - b.g_star_ci_low < 15
    assert b.g_star_of_dataset_best == pytest.approx(0.6, abs=0.03)
    assert b.g_star_of_max_target == pytest.approx(0.5, abs=0.03)
    assert b.rising_slope == pytest.approx(1.0, abs=0.1)
    assert b.controllable_low == 0.0 and b.controllable_high == pytest.approx(60, abs=3)


def test_step_at_half_is_a_jump_then_plateau():
    b = analyze(curve(lambda t: 30.0 if t < 60 else 90.0))
    assert b.classification == "saturates" and b.shape == "step"
    assert b.g_star == pytest.approx(55, abs=5.01)  # halfway between the targets 50 and 60
    assert b.g_star_ci_low <= b.g_star <= b.g_star_ci_high
    assert b.controllable_low is None  # two levels: no range the target steers
    # a clear jump: every resample picks the gap 50–60, and the interval is that gap, not
    # the zero-width [55, 55] of the midpoints (a rule "CI inside a range" would pass it)
    assert (b.g_star_ci_low, b.g_star_ci_high) == (50.0, 60.0)


def test_a_step_whose_gap_the_resamples_disagree_on_gets_every_gap_they_pick():
    """Seeds that jump at different targets: the interval spans the gaps they pick."""
    rng = np.random.default_rng(3)
    rows = []
    for s, at in enumerate([40, 60, 60, 80]):  # seed s jumps just above `at`
        for t in TARGETS:
            for _ in range(5):
                rows.append((s, t, (30.0 if t <= at else 90.0) + rng.normal(0, 2.0)))
    b = analyze(pd.DataFrame(rows, columns=["seed", "target", "return"]))
    assert b.classification == "saturates" and b.shape == "step"
    assert b.g_star_ci_low <= 40.0 and b.g_star_ci_high >= 90.0  # the gaps 40–50 … 80–90
    assert b.g_star_ci_low in TARGETS and b.g_star_ci_high in TARGETS


def test_flat_curve_ignores_the_target():
    b = analyze(curve(lambda t: 40.0, noise=5.0))
    assert b.classification == "ignores"
    assert b.controllable_low is None and b.g_star is None
    assert abs(b.slope) < 0.1


def test_barely_reacting_curve_ignores_the_target():
    b = analyze(curve(lambda t: 40.0 + 0.03 * t, noise=1.0))  # rises 3.6 < 5 points
    assert b.classification == "ignores"
    assert -TOLERANCE < b.rise_ci_low < b.rise < b.rise_ci_high < TOLERANCE


def test_a_small_but_real_rise_is_not_ignores():
    """DDT on hopper-medium rose from 27 to 39 (Spearman 0.98): the old rule (rise < 10% of
    the target range) called it "ignores"; a rise whose CI excludes the tolerance follows."""
    b = analyze(curve(lambda t: 27.0 + 0.1 * t, noise=4.0), best=45.0, mean=35.0)
    assert b.rise_ci_low > TOLERANCE
    assert b.classification == "follows"


def test_narrow_data_cannot_tell_ignores():
    """The dataset's best is 3 points above its mean (< the tolerance): a flat curve is what
    any model that stays inside the data would show, so the report cannot tell."""
    b = analyze(curve(lambda t: 40.0, noise=1.0), best=43.0, mean=40.0)
    assert b.classification == "cannot tell"
    assert b.data_spread == pytest.approx(3.0)


def test_a_noisy_flat_curve_cannot_tell():
    """Too noisy for the equivalence test: the rise's CI is wider than ±5 and covers 0."""
    b = analyze(curve(lambda t: 40.0, noise=60.0, seeds=2, episodes=3))
    assert b.rise_ci_low < -TOLERANCE or b.rise_ci_high > TOLERANCE
    assert b.rise_ci_low < 0 < b.rise_ci_high
    assert b.classification == "cannot tell"


def test_a_falling_curve_is_erratic_not_follows():
    b = analyze(curve(lambda t: 80.0 - 0.5 * t, noise=2.0))
    assert b.rise_ci_high < 0 and b.classification == "erratic"


@pytest.mark.parametrize("n_targets, episodes", [(4, 5), (13, 2)])
def test_too_small_a_sweep_gets_no_class(n_targets, episodes):
    rows = [
        (
            s,
            t,
            t,
        )
        for s in range(2)
        for t in np.linspace(0, 120, n_targets)
        for _ in range(episodes)
    ]
    b = analyze(pd.DataFrame(rows, columns=["seed", "target", "return"]))
    assert b.classification == "too few points"


def test_noisy_curve_is_erratic():
    rng = np.random.default_rng(7)
    jumps = dict(zip(TARGETS, rng.uniform(0, 100, len(TARGETS)), strict=True))
    b = analyze(curve(lambda t: jumps[t], noise=2.0))
    assert b.classification == "erratic"
    assert b.r2 < 0.6 and b.lack_of_fit_p < 0.01


def test_single_seed_and_bootstrap_are_reproducible():
    df = curve(lambda t: min(t, 60.0), seeds=1)
    a, b = analyze(df), analyze(df)
    assert a == b and a.slope_ci_low is None
    assert a.n_seeds == 1 and a.n_targets == 13 and a.n_episodes == 65


def test_slope_interval_spans_the_seeds_disagreement():
    """Seeds with slopes 0.2, 0.5 and 0.8: the interval is wide and covers their mean."""
    rows = [(s, t, b * t) for s, b in enumerate((0.2, 0.5, 0.8)) for t in TARGETS for _ in range(3)]
    b = analyze(pd.DataFrame(rows, columns=["seed", "target", "return"]))
    assert b.slope == pytest.approx(0.5)
    half = 4.303 * 0.3 / np.sqrt(3)  # t(0.975, 2) · std / √3
    assert (b.slope_ci_low, b.slope_ci_high) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-3)
