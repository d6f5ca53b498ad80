"""The report's figures, each written as PNG and SVG."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dtbench.analysis.stats import bootstrap_ci  # noqa: E402
from dtbench.report.cells import Curve  # noqa: E402


def _seeds(n: int) -> str:
    return f"{n} seed" if n == 1 else f"{n} seeds"


def _save(fig, out: Path, name: str) -> list[Path]:
    paths = []
    for ext in ("png", "svg"):
        p = out / f"{name}.{ext}"
        fig.savefig(p, dpi=130 if ext == "png" else None, bbox_inches="tight")
        paths.append(p)
    plt.close(fig)
    return paths


def _grid(n: int):
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.2 * cols, 4.3 * rows), squeeze=False, layout="constrained"
    )
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat


def _band(c: Curve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean normalized return per target and a 95% CI band: across training seeds when there
    are several, else across episodes."""
    per_seed = c.per_seed_means()
    if len(per_seed) >= 2:
        cis = [bootstrap_ci(per_seed[:, j]) for j in range(per_seed.shape[1])]
    else:
        t = c.items[0].sweep.table
        cis = list(zip(t["normalized_ci_low"], t["normalized_ci_high"], strict=True))
    lo, hi = (np.array(v, float) for v in zip(*cis, strict=True))
    return per_seed.mean(0), lo, hi


def final_only(curves: list[Curve]) -> list[Curve]:
    """The curves a figure draws: a kept checkpoint's curve (its config says "weights") is
    left out where the same cell's final-weights curve is there (the report's checkpoints
    table has it); one with no final twin stays."""

    def key(c) -> tuple:
        return c.dataset, tuple(sorted((k, str(v)) for k, v in c.config.items() if k != "weights"))

    finals = {key(c) for c in curves if "weights" not in c.config}
    return [c for c in curves if "weights" not in c.config or key(c) not in finals]


LEGEND_INSIDE = 8  # entries a panel's legend holds inside its axes; more go beside it


def _legend(ax) -> None:
    if len(ax.get_legend_handles_labels()[1]) <= LEGEND_INSIDE:
        ax.legend(fontsize=7, loc="upper left")
    else:  # a study's many configurations would cover the axes
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)


def response_figure(curves: list[Curve], boundaries: dict, out: Path) -> list[Path]:
    """Achieved vs target (normalized), one panel per dataset: the DT paper's Fig. 7 with the
    oracle and dataset-best lines, CI bands, and each saturating curve's boundary g*."""
    curves = final_only(curves)
    datasets = sorted({c.dataset for c in curves})
    fig, axes = _grid(len(datasets))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, ds in zip(axes, datasets, strict=False):
        cs = [c for c in curves if c.dataset == ds]
        env = cs[0].env
        x_all = np.concatenate([c.env.normalize(c.targets) for c in cs])
        lim = (min(0.0, x_all.min()), x_all.max())
        ax.plot(lim, lim, color="0.6", ls=":", lw=1.2, label="oracle (achieved = target)")
        best = env.normalize(cs[0].p["dataset_best_return"])
        ax.axhline(best, color="0.35", ls="--", lw=1.0, label="best episode in dataset")
        for k, c in enumerate(cs):
            col = colors[k % len(colors)]
            x = env.normalize(c.targets)
            mean, lo, hi = _band(c)
            ax.plot(x, mean, "-o", ms=3.5, color=col, label=f"{c.label} ({_seeds(len(c.items))})")
            ax.fill_between(x, lo, hi, color=col, alpha=0.18, lw=0)
            b = boundaries.get((c.dataset, c.label))
            if b is not None and b.g_star is not None:
                ax.axvline(b.g_star, color=col, ls="--", lw=1.0)
                if b.g_star_ci_low is not None:
                    ax.axvspan(b.g_star_ci_low, b.g_star_ci_high, color=col, alpha=0.07)
        ax.set_title(ds)
        ax.set_xlabel("target return (normalized)")
        ax.set_ylabel("achieved return (normalized)")
        ax.grid(alpha=0.25)
        _legend(ax)
    fig.suptitle(
        "Achieved vs target return (dashed verticals: boundary g*, shaded: its 95% CI)", fontsize=10
    )
    return _save(fig, out, "response")


def loss_figure(curves: list[Curve], out: Path) -> list[Path]:
    curves = final_only(curves)  # a kept checkpoint's run is its final curve's: same losses
    datasets = sorted({c.dataset for c in curves})
    fig, axes = _grid(len(datasets))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drew = False
    for ax, ds in zip(axes, datasets, strict=False):
        for k, c in enumerate(x for x in curves if x.dataset == ds):
            for j, it in enumerate(c.items):
                if it.metrics is None:
                    continue
                m = it.metrics
                ax.plot(
                    m["step"],
                    m["loss"],
                    color=colors[k % len(colors)],
                    alpha=0.8,
                    lw=1,
                    label=c.label if j == 0 else None,
                )
                drew = True
        ax.set_title(ds)
        ax.set_xlabel("gradient step")
        ax.set_ylabel("action MSE (training)")
        ax.set_yscale("log")
        ax.grid(alpha=0.25)
        if ax.get_legend_handles_labels()[0]:
            _legend(ax)
    fig.suptitle("Training loss (one line per seed)", fontsize=10)
    if not drew:
        plt.close(fig)
        return []
    return _save(fig, out, "loss")


def _context_families(curves: list[Curve]) -> dict[tuple[str, str], list[Curve]]:
    """(dataset, family key) -> the cells that differ in K only, final weights where a cell has
    them. A family exposure-matched to m targets (match_targets = m) takes as its K = m point
    the plain cell of K = m with otherwise the same settings: at K = m matching changes no
    batch (round(batch · m / m) = batch), so that cell is the same experiment."""

    def key(c, drop=()) -> str:
        skip = {"context", *drop}
        return json.dumps({k: v for k, v in c.config.items() if k not in skip}, default=str)

    curves = final_only(curves)
    fams: dict[tuple[str, str], list[Curve]] = {}
    plain: dict[tuple, Curve] = {}  # (dataset, settings but K and matching, K) -> plain cell
    for c in curves:
        fams.setdefault((c.dataset, key(c)), []).append(c)
        if not c.config.get("match_targets"):
            plain[(c.dataset, key(c, ("match_targets",)), c.config.get("context"))] = c
    for c in curves:
        m = c.config.get("match_targets")
        twin = plain.get((c.dataset, key(c, ("match_targets",)), m)) if m else None
        fam = fams[(c.dataset, key(c))]
        if twin is not None and twin not in fam:
            fam.append(twin)
    return fams


def context_figure(curves: list[Curve], scores, out: Path) -> list[Path]:
    """Score against context length K per family (cells that differ in K only), per dataset
    (only where K varies); final weights where a cell has them (`final_only`)."""
    if scores.empty:
        return []
    row = {(r.dataset, r.label): r for r in scores.itertuples()}
    fams = {
        k: sorted(v, key=lambda c: c.config.get("context", 0))
        for k, v in _context_families(curves).items()
        if len({c.config.get("context") for c in v}) >= 2
        and all((c.dataset, c.label) in row for c in v)
    }
    if not fams:
        return []
    datasets = sorted({ds for ds, _ in fams})
    fig, axes = _grid(len(datasets))
    for ax, ds in zip(axes, datasets, strict=False):
        for (d, _), cells in sorted(fams.items()):
            if d != ds:
                continue
            rs = [row[(c.dataset, c.label)] for c in cells]
            matched = [r for r, c in zip(rs, cells, strict=True) if c.config.get("match_targets")]
            ax.errorbar(
                [r.context for r in rs],
                [r.score_mean for r in rs],
                yerr=[0.0 if not np.isfinite(r.score_std) else r.score_std for r in rs],
                fmt="-o",
                capsize=3,
                label=(matched or rs)[0].family,
            )
        ax.set_xscale("log", base=2)
        ax.set_title(ds)
        ax.set_xlabel("context length K")
        ax.set_ylabel("normalized score (± std over seeds)")
        ax.grid(alpha=0.25)
        _legend(ax)
    fig.suptitle("Context length", fontsize=10)
    return _save(fig, out, "context")
