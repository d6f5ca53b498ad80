"""The overfitting boundary of a response curve (docs/methods.md, "Boundary analysis").

A response curve is one model on one dataset: achieved return against target return, with
episodes from one or more training seeds. Everything here works in D4RL-normalized units
(0 = random, 100 = expert) for both axes, so slopes compare across envs.

Four shapes are fitted by least squares to the per-episode returns:
    flat    y = c
    linear  y = a + b·x
    hinge   y = a + b·min(x, g)          rises, then stops at g (a plateau)
    step    y = c₁ if x < g else c₂      jumps at g, flat on both sides
and the one with the lowest BIC is kept. Every curve is also tested against the null "the
target changes nothing": its rise (the least-squares slope of the target means times the
tested range, in normalized points) gets a 95% CI from a hierarchical bootstrap (training
seeds resampled, then episodes within each (seed, target)). The curve is then classified:
    too few points  fewer than MIN_TARGETS targets or MIN_EPISODES episodes a target;
    erratic    the best shape leaves most of the between-target variation unexplained
               (R² of the target means < 0.6) although that variation is real (lack-of-fit
               F-test, p < 0.01), or the rise is significantly negative;
    ignores    the rise's CI lies inside ±TOLERANCE (an equivalence test: the target is
               shown to change the return by less than TOLERANCE points);
    cannot tell  the rise's CI lies inside ±TOLERANCE but the dataset's best episode is
               within TOLERANCE of its mean (no model could show a larger rise inside the
               data), or the CI neither excludes 0 nor lies inside the tolerance (too noisy);
    saturates  the rise is significant (CI above 0) and the best shape is a hinge or step
               with its breakpoint g* inside the tested range;
    follows    the rise is significant, otherwise.
g* gets a 95% CI from the same hierarchical bootstrap; the chosen shape is refitted on each
resample. A step's breakpoint is the midpoint of the two tested targets it falls between,
and the data say no more than that it lies in that gap: its CI runs from the lower target
of the gaps the resamples pick (2.5th percentile) to their upper target (97.5th), so a jump
every resample puts in one gap gets that gap, never a zero-width interval.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy import stats

from dtbench.analysis.stats import seed_stats

SHAPES = ("flat", "linear", "hinge", "step")
N_PARAMS = {"flat": 1, "linear": 2, "hinge": 3, "step": 3}
R2_ERRATIC = 0.6
LOF_P = 0.01
TOLERANCE = 5.0  # normalized points over the tested range: a smaller rise is "no effect"
MIN_TARGETS = 5  # fewer targets cannot separate a flat, a linear and a hinged curve
MIN_EPISODES = 3  # episodes a target, for the within-target spread the tests need
CONTROL_SLOPE = 0.25  # local slope (achieved per target) that still counts as controllable
GRID = 200  # candidate breakpoints for the hinge


@dataclass
class Fit:
    shape: str
    params: dict[str, float]
    sse: float
    bic: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        p = self.params
        if self.shape == "flat":
            return np.full_like(x, p["c"], dtype=float)
        if self.shape == "linear":
            return p["a"] + p["b"] * x
        if self.shape == "hinge":
            return p["a"] + p["b"] * np.minimum(x, p["g"])
        return np.where(x < p["g"], p["c1"], p["c2"])


def _bic(sse: float, n: int, k: int) -> float:
    return n * np.log(max(sse, 1e-12) / n) + (k + 1) * np.log(n)


def _ols(cols: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    coef, *_ = np.linalg.lstsq(cols, y, rcond=None)
    r = y - cols @ coef
    return coef, float(r @ r)


def fit_shape(shape: str, x: np.ndarray, y: np.ndarray) -> Fit:
    """Least-squares fit of one shape to points (x, y); breakpoints by search."""
    n = len(y)
    ones = np.ones_like(x)
    if shape == "flat":
        c = float(y.mean())
        sse = float(((y - c) ** 2).sum())
        return Fit(shape, {"c": c}, sse, _bic(sse, n, 1))
    if shape == "linear":
        (a, b), sse = _ols(np.column_stack([ones, x]), y)
        return Fit(shape, {"a": float(a), "b": float(b)}, sse, _bic(sse, n, 2))
    xs = np.unique(x)
    if shape == "hinge":
        best = None
        # g between the second-lowest and highest tested target: a hinge at the lowest
        # target is a flat line, one at the highest a straight line
        for g in np.linspace(xs[min(1, len(xs) - 1)], xs[-1], GRID):
            (a, b), sse = _ols(np.column_stack([ones, np.minimum(x, g)]), y)
            if best is None or sse < best[0]:
                best = (sse, a, b, g)
        sse, a, b, g = best
        return Fit(shape, {"a": float(a), "b": float(b), "g": float(g)}, sse, _bic(sse, n, 3))
    # step: breakpoints halfway between consecutive tested targets
    best = None
    for lo, hi in zip(xs[:-1], xs[1:], strict=True):
        g = (lo + hi) / 2
        left, right = y[x < g], y[x >= g]
        sse = float(((left - left.mean()) ** 2).sum() + ((right - right.mean()) ** 2).sum())
        if best is None or sse < best[0]:
            best = (sse, float(left.mean()), float(right.mean()), g)
    if best is None:  # a single tested target: no step is possible
        return Fit(
            shape, {"c1": float(y.mean()), "c2": float(y.mean()), "g": float(xs[0])}, np.inf, np.inf
        )
    sse, c1, c2, g = best
    return Fit(shape, {"c1": c1, "c2": c2, "g": float(g)}, sse, _bic(sse, n, 3))


def best_fit(x: np.ndarray, y: np.ndarray) -> tuple[Fit, dict[str, Fit]]:
    fits = {s: fit_shape(s, x, y) for s in SHAPES}
    return min(fits.values(), key=lambda f: f.bic), fits


@dataclass
class Boundary:
    """What the report says about one response curve (normalized units unless noted)."""

    classification: str  # follows | saturates | ignores | erratic
    shape: str  # the fitted shape behind the class
    g_star: float | None  # normalized target beyond which the model stops following
    g_star_ci_low: float | None
    g_star_ci_high: float | None
    g_star_raw: float | None
    g_star_of_dataset_best: float | None  # g* as a fraction of the dataset's best return
    controllable_low: float | None  # targets over which the fitted local slope ≥ 0.25
    controllable_high: float | None
    slope: float  # OLS slope of achieved vs target over the tested range
    slope_ci_low: float | None  # 95% t-interval of the per-seed slopes (None with one seed)
    slope_ci_high: float | None
    g_star_of_max_target: float | None  # g* as a fraction of the highest tested target
    rising_slope: float | None  # b of the kept linear or hinge shape (its slope before g*)
    spearman: float  # rank correlation of target and mean achieved
    tracking_error: float  # mean |achieved − target| over targets (vs the oracle)
    r2: float  # of the best shape, on the target means
    lack_of_fit_p: float
    rise: float  # rise over the tested range: OLS slope of the target means × the range
    rise_ci_low: float | None  # 95% hierarchical-bootstrap CI of the rise
    rise_ci_high: float | None
    data_spread: float  # the dataset's best episode − its mean (normalized)
    n_targets: int
    n_episodes: int
    n_seeds: int
    bootstrap_resamples: int

    def to_dict(self) -> dict:
        return asdict(self)


def _rise(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of the target means times the tested range (normalized points)."""
    xs = np.unique(x)
    if len(xs) < 2:
        return 0.0
    means = np.array([y[x == v].mean() for v in xs])
    return float(np.polyfit(xs, means, 1)[0] * (xs[-1] - xs[0]))


def _shape_stats(best: Fit, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """R² of the kept shape on the target means, and the lack-of-fit p."""
    xs = np.unique(x)
    means = np.array([y[x == v].mean() for v in xs])
    counts = np.array([(x == v).sum() for v in xs])
    pred = best.predict(xs)
    ss_between = float((counts * (means - y.mean()) ** 2).sum())
    ss_lof = float((counts * (means - pred) ** 2).sum())
    ss_pe = float(sum(((y[x == v] - y[x == v].mean()) ** 2).sum() for v in xs))
    df_lof = len(xs) - N_PARAMS[best.shape]
    df_pe = len(y) - len(xs)
    if df_lof > 0 and df_pe > 0 and ss_pe > 0:
        p_lof = float(stats.f.sf((ss_lof / df_lof) / (ss_pe / df_pe), df_lof, df_pe))
    else:
        p_lof = 1.0 if ss_lof <= 1e-9 * max(ss_between, 1.0) else 0.0
    r2 = 1.0 - ss_lof / ss_between if ss_between > 0 else 1.0
    return r2, p_lof


def classify(
    best: Fit, xs: np.ndarray, r2: float, p_lof: float, rise_ci: tuple, data_spread: float
) -> str:
    """The class of a curve from its kept shape and its rise's CI (module docstring)."""
    lo, hi = rise_ci
    if best.shape != "flat" and r2 < R2_ERRATIC and p_lof < LOF_P:
        return "erratic"
    if lo > -TOLERANCE and hi < TOLERANCE:
        return "ignores" if data_spread >= TOLERANCE else "cannot tell"
    if hi < 0:
        return "erratic"  # achieved falls as the target rises
    if lo <= 0:
        return "cannot tell"
    interior = (
        best.shape in ("hinge", "step")
        and best.params["g"] < xs[-1] - 1e-9
        and (best.shape == "step" or best.params["g"] > xs[0] + 1e-9)
    )
    return "saturates" if interior else "follows"


def _controllable(best: Fit, cls: str, xs: np.ndarray) -> tuple[float | None, float | None]:
    if cls not in ("follows", "saturates"):
        return None, None
    if best.shape == "linear":
        return (float(xs[0]), float(xs[-1])) if best.params["b"] >= CONTROL_SLOPE else (None, None)
    if best.shape == "hinge":
        if best.params["b"] >= CONTROL_SLOPE:
            return float(xs[0]), float(min(best.params["g"], xs[-1]))
        return None, None
    return None, None  # a step: two levels, no range over which the target steers the return


class _Resampler:
    """Hierarchical bootstrap draws: training seeds with replacement, then episodes with
    replacement within each (seed, target). Returns (x, y) arrays."""

    def __init__(self, df: pd.DataFrame) -> None:
        self.x, self.y = df["x"].to_numpy(), df["y"].to_numpy()
        groups = df.reset_index(drop=True).groupby(["seed", "x"]).indices
        self.by_seed: dict = {}  # seed -> one array of row positions per target
        for (s, _), rows in sorted(groups.items()):
            self.by_seed.setdefault(s, []).append(rows)
        self.seeds = list(self.by_seed)

    def draw(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        picked = rng.integers(len(self.seeds), size=len(self.seeds))
        idx = np.concatenate(
            [
                g[rng.integers(len(g), size=len(g))]
                for k in picked
                for g in self.by_seed[self.seeds[k]]
            ]
        )
        return self.x[idx], self.y[idx]


def analyze_curve(
    episodes: pd.DataFrame,
    ref_min: float,
    ref_max: float,
    dataset_best: float,
    dataset_mean: float,
    n_boot: int = 300,
    seed: int = 0,
) -> Boundary:
    """Boundary analysis of one curve. `episodes` has columns seed, target, return (raw)."""
    norm = 100.0 / (ref_max - ref_min)
    df = pd.DataFrame(
        {
            "seed": episodes["seed"].to_numpy(),
            "x": (episodes["target"].to_numpy() - ref_min) * norm,
            "y": (episodes["return"].to_numpy() - ref_min) * norm,
        }
    )
    x, y = df["x"].to_numpy(), df["y"].to_numpy()
    best, _ = best_fit(x, y)
    r2, p_lof = _shape_stats(best, x, y)
    xs = np.unique(x)
    per_target = df.groupby(["seed", "x"]).size()  # episodes of each sweep at each target
    spread = (dataset_best - dataset_mean) * norm
    rise = _rise(x, y)
    rng = np.random.default_rng(seed)
    draws = _Resampler(df)
    resamples = [draws.draw(rng) for _ in range(n_boot)]
    rises = [_rise(rx, ry) for rx, ry in resamples]
    rise_ci = tuple(float(v) for v in np.percentile(rises, [2.5, 97.5])) if rises else (0, 0)
    if len(xs) < MIN_TARGETS or per_target.min() < MIN_EPISODES:
        cls = "too few points"
    else:
        cls = classify(best, xs, r2, p_lof, rise_ci, spread)
    means = np.array([y[x == v].mean() for v in xs])
    slope = float(np.polyfit(xs, means, 1)[0]) if len(xs) > 1 else float("nan")
    s_lo = s_hi = None
    per_seed = []
    for _, sub in df.groupby("seed"):
        sx = np.unique(sub["x"])
        if len(sx) > 1:
            sm = [sub["y"][sub["x"] == v].mean() for v in sx]
            per_seed.append(float(np.polyfit(sx, sm, 1)[0]))
    if len(per_seed) > 1:
        _, _, s_lo, s_hi = seed_stats(np.array(per_seed))
    # a constant curve has no rank order: report no correlation rather than NaN
    varies = len(xs) > 2 and np.ptp(means) > 0
    rho = float(stats.spearmanr(xs, means).statistic) if varies else 0.0
    g = ci_lo = ci_hi = None
    if cls == "saturates":
        g = best.params["g"]
        gs = np.array([fit_shape(best.shape, rx, ry).params["g"] for rx, ry in resamples])
        if best.shape == "step":  # a jump is only known to lie between two tested targets
            lo_t = np.array([xs[xs < v].max() for v in gs])
            hi_t = np.array([xs[xs > v].min() for v in gs])
            ci_lo, ci_hi = float(np.percentile(lo_t, 2.5)), float(np.percentile(hi_t, 97.5))
        else:
            ci_lo, ci_hi = (float(v) for v in np.percentile(gs, [2.5, 97.5]))
    lo, hi = _controllable(best, cls, xs)
    g_raw = None if g is None else g / norm + ref_min
    return Boundary(
        classification=cls,
        shape=best.shape,
        g_star=g,
        g_star_ci_low=ci_lo,
        g_star_ci_high=ci_hi,
        g_star_raw=g_raw,
        g_star_of_dataset_best=None if g_raw is None else g_raw / dataset_best,
        controllable_low=lo,
        controllable_high=hi,
        slope=slope,
        slope_ci_low=s_lo,
        slope_ci_high=s_hi,
        g_star_of_max_target=None if g is None else g / float(xs.max()),
        rising_slope=best.params["b"] if best.shape in ("linear", "hinge") else None,
        spearman=rho,
        tracking_error=float(np.abs(means - xs).mean()),
        r2=float(r2),
        lack_of_fit_p=p_lof,
        rise=rise,
        rise_ci_low=rise_ci[0] if n_boot else None,
        rise_ci_high=rise_ci[1] if n_boot else None,
        data_spread=float(spread),
        n_targets=len(xs),
        n_episodes=len(df),
        n_seeds=int(df["seed"].nunique()),
        bootstrap_resamples=n_boot,
    )
