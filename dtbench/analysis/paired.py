"""Comparisons of two models on one dataset, paired by initial state.

Every model of a report is swept with the same reset seeds, so episode e at target t starts
from the same state for every model: the pair (target, reset seed) is the unit of pairing.
With one training seed on a side there is no interval: resampling pairs alone would leave
out the run-to-run spread, which is most of the uncertainty of a comparison.
A difference A − B is bootstrapped hierarchically: training seeds are resampled on each side
(they are independent runs), then the (target, reset seed) pairs are resampled — jointly for
A and B when paired, so that an easy start counts for both. Without shared pairs (the sweeps
used other reset seeds or targets) the pairs are resampled on each side separately, and the
row says so.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

N_BOOT = 4000


@dataclass
class Difference:
    diff: float  # mean of A − mean of B (normalized points)
    ci_low: float
    ci_high: float
    p: float  # two-sided bootstrap p of "no difference"
    seeds_a: int
    seeds_b: int
    pairs: int  # (target, reset seed) pairs per training seed
    paired: bool
    method: str

    def to_dict(self) -> dict:
        return asdict(self)


def _matrix(eps: pd.DataFrame) -> tuple[np.ndarray, list]:
    """(training seeds × pairs) of normalized returns, pairs sorted by (target, reset): the
    mean where a pair repeats, NaN where a seed lacks it, NaN values left out — what
    DataFrame.pivot_table gives, in numpy (docs/benchmarks.md: a report makes thousands)."""
    eps = eps[eps["value"].notna()]
    seeds, row = np.unique(eps["train_seed"].to_numpy(), return_inverse=True)
    targets, t = np.unique(eps["target"].to_numpy(), return_inverse=True)
    resets, r = np.unique(eps["reset"].to_numpy(), return_inverse=True)
    pairs, col = np.unique(t * len(resets) + r, return_inverse=True)  # sorted by (target, reset)
    total = np.zeros((len(seeds), len(pairs)))
    count = np.zeros_like(total)
    np.add.at(total, (row, col), eps["value"].to_numpy(float))
    np.add.at(count, (row, col), 1.0)
    keys = [(targets[k // len(resets)].item(), resets[k % len(resets)].item()) for k in pairs]
    with np.errstate(invalid="ignore"):
        return total / count, keys


def difference(a: pd.DataFrame, b: pd.DataFrame, n_boot: int = N_BOOT, seed: int = 0) -> Difference:
    """A − B from episode tables with columns train_seed, target, reset, value."""
    ma, ka = _matrix(a)
    mb, kb = _matrix(b)
    paired = ka == kb and not np.isnan(ma).any() and not np.isnan(mb).any()
    rng = np.random.default_rng(seed)
    diff = float(np.nanmean(ma) - np.nanmean(mb))
    pairs = int(min(ma.shape[1], mb.shape[1]))
    if min(len(ma), len(mb)) < 2:  # run-to-run spread is unknown: no interval claims it
        nan = float("nan")
        how = "one training seed on a side: no interval (run-to-run spread unknown)"
        return Difference(diff, nan, nan, nan, len(ma), len(mb), pairs, paired, how)
    sa = rng.integers(len(ma), size=(n_boot, len(ma)))
    sb = rng.integers(len(mb), size=(n_boot, len(mb)))
    pa = rng.integers(ma.shape[1], size=(n_boot, ma.shape[1]))
    pb = pa if paired else rng.integers(mb.shape[1], size=(n_boot, mb.shape[1]))
    # mean over resampled seeds and pairs: seeds' rows first, then the pair columns
    da = np.nanmean(np.take_along_axis(ma[sa], pa[:, None, :], axis=2), axis=(1, 2))
    db = np.nanmean(np.take_along_axis(mb[sb], pb[:, None, :], axis=2), axis=(1, 2))
    boots = da - db
    lo, hi = (float(v) for v in np.percentile(boots, [2.5, 97.5]))
    tail = min((boots <= 0).mean(), (boots >= 0).mean())
    p = float(min(1.0, max(2 * tail, 1.0 / n_boot)))
    how = "paired by (target, reset seed)" if paired else "unpaired: the sweeps share no pairs"
    method = (
        f"hierarchical bootstrap, {n_boot} resamples: training seeds, then "
        f"(target, reset seed) pairs, {how}"
    )
    return Difference(diff, lo, hi, p, len(ma), len(mb), pairs, paired, method)
