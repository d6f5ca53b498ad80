"""The report's tables: scores at declared points, boundaries, twins, paired comparisons,
aggregates across datasets, cost."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dtbench.analysis.boundary import Boundary, analyze_curve
from dtbench.analysis.paired import difference
from dtbench.analysis.stats import seed_stats
from dtbench.errors import UserError
from dtbench.report.cells import Curve
from dtbench.train.rundir import training_seconds

SCORE_POINTS = ("paper", "paper_low", "data_best", "best")


def score_points(c: Curve) -> dict[str, float | None]:
    """Raw target of each declared score point, or None when the sweep lacks it: the DT
    paper's high and low targets for the env, the target nearest the dataset's best return
    (within 1% of it), and the best target (chosen after the fact)."""
    t = c.targets
    hi, lo = c.env.dt_targets

    def swept(v: float, rtol: float = 1e-6) -> float | None:
        i = int(np.argmin(np.abs(t - v)))
        return float(t[i]) if np.isclose(t[i], v, rtol=rtol) else None

    means = c.per_seed_means().mean(0)
    return {
        "paper": swept(hi),
        "paper_low": swept(lo),
        "data_best": swept(c.p["dataset_best_return"], rtol=0.01),
        "best": float(t[int(np.argmax(means))]),
    }


def headline_target(c: Curve, score_at: str | None) -> tuple[float, str]:
    """The target of the headline score and how it was chosen. None: the DT paper's high
    target when swept, else the highest target (said so)."""
    points = score_points(c)
    if score_at is None:
        if points["paper"] is not None:
            return points["paper"], "paper"
        return float(c.targets.max()), "highest (paper target not swept)"
    key = score_at.replace("-", "_")
    if key in SCORE_POINTS:
        if points[key] is None:
            raise UserError(_not_swept(c, score_at))
        return points[key], key
    from dtbench.evaluate.targets import parse_targets

    want = float(parse_targets(score_at, c.env, 0.0, 1.0)[0])
    i = int(np.argmin(np.abs(c.targets - want)))
    if not np.isclose(c.targets[i], want, rtol=1e-4, atol=1e-3):
        raise UserError(_not_swept(c, score_at))
    return float(c.targets[i]), "chosen"


def _not_swept(c: Curve, score_at: str) -> str:
    norm = ", ".join(f"{c.env.normalize(v):.1f}" for v in c.targets)
    return f"--score-at {score_at}: not swept for {c.dataset} {c.label} (swept, normalized: {norm})"


def _at(c: Curve, target: float) -> np.ndarray:
    return c.per_seed_means()[:, int(np.argmin(np.abs(c.targets - target)))]


def scores_table(curves: list[Curve], score_at: str | None = None) -> pd.DataFrame:
    rows = []
    for c in curves:
        env = c.env
        target, how = headline_target(c, score_at)
        per_seed = _at(c, target)
        m, sd, lo, hi = seed_stats(per_seed)
        best_raw = c.p["dataset_best_return"]
        raw = per_seed / 100.0 * (env.ref_max - env.ref_min) + env.ref_min
        own = 100.0 * (raw - env.ref_min) / (best_raw - env.ref_min)
        points = score_points(c)
        row = {
            "dataset": c.dataset,
            "model": c.model,
            "context": c.config.get("context", c.p["context"]),
            "label": c.label,
            "family": c.label.replace(f" K={c.config.get('context', c.p['context'])}", ""),
            "seeds": len(c.items),
            "episodes_per_seed": c.p["episodes_per_target"],
            "score_target": float(env.normalize(target)),
            "score_target_raw": target,
            "score_at": how,
            "score_mean": m,
            "score_std": sd,
            "score_ci_low": lo,
            "score_ci_high": hi,
            "score_of_dataset_best_mean": float(own.mean()),
        }
        for name, t in points.items():
            row[f"at_{name}"] = None if t is None else float(_at(c, t).mean())
        row["best_target"] = float(env.normalize(points["best"]))
        row["checkpoint"] = ", ".join(sorted({it.p["checkpoint"] for it in c.items}))
        rows.append(row)
    return pd.DataFrame(rows)


def boundaries_table(curves: list[Curve], n_boot: int = 300) -> tuple[pd.DataFrame, dict]:
    rows, by_label = [], {}
    for c in curves:
        b: Boundary = analyze_curve(
            c.episodes(),
            c.env.ref_min,
            c.env.ref_max,
            c.p["dataset_best_return"],
            c.p["dataset_mean_return"],
            n_boot=n_boot,
        )
        by_label[(c.dataset, c.label)] = b
        rows.append({"dataset": c.dataset, "label": c.label, **b.to_dict()})
    return pd.DataFrame(rows), by_label


def _twin_key(c: Curve) -> str:
    cfg = {k: v for k, v in c.config.items() if k not in ("model", "adaln_init")}
    return f"{c.dataset}|{sorted(cfg.items())}"


def twins_table(curves: list[Curve]) -> pd.DataFrame:
    """Each return-conditioned cell against its unconditioned twin (bc with the same network
    and schedule on the same dataset) at every target: what conditioning adds, paired."""
    bcs = {_twin_key(c): c for c in curves if c.model == "bc"}
    rows = []
    for c in curves:  # bc shares its network with dt and ddt only
        twin = bcs.get(_twin_key(c)) if c.model in ("dt", "ddt") else None
        if twin is None or list(twin.targets) != list(c.targets):
            continue
        for t in c.targets:
            d = difference(c.paired_episodes(t), twin.paired_episodes(t))
            rows.append(
                {
                    "dataset": c.dataset,
                    "label": c.label,
                    "twin": twin.label,
                    "target": float(c.env.normalize(t)),
                    **d.to_dict(),
                }
            )
    return pd.DataFrame(rows, columns=_DIFF_COLS_TWIN)


_DIFF = ["diff", "ci_low", "ci_high", "p", "seeds_a", "seeds_b", "pairs", "paired", "method"]
_DIFF_COLS_TWIN = ["dataset", "label", "twin", "target", *_DIFF]


def cost_table(curves: list[Curve]) -> pd.DataFrame:
    rows = []
    for c in curves:
        sps, wall, params = [], [], []
        for it in c.items:
            if it.metrics is not None and len(it.metrics):
                sps.append(float(it.metrics["steps_per_s"].median()))
                wall.append(training_seconds(it.metrics.to_dict("records")))
            if it.run_meta is not None:
                params.append(it.run_meta.get("parameters"))
        eval_sps = [it.p.get("env_steps_per_s") for it in c.items if it.p.get("env_steps_per_s")]
        per_step = exposure(c.config)
        rows.append(
            {
                "dataset": c.dataset,
                "label": c.label,
                "parameters": params[0] if params else None,
                "targets_per_step": per_step,
                "targets_seen": per_step * c.config["steps"] if per_step else None,
                "train_steps_per_s": float(np.median(sps)) if sps else None,
                "train_wall_s_mean": float(np.mean(wall)) if wall else None,
                "eval_env_steps_per_s": float(np.median(eval_sps)) if eval_sps else None,
            }
        )
    return pd.DataFrame(rows)


def exposure(cfg: dict) -> int | None:
    """Action targets in one training batch: batch × K, with the batch raised by exposure
    matching (segments are right-padded at episode ends: this counts the positions)."""
    if "batch_size" not in cfg or "context" not in cfg:
        return None
    k, batch, ref = int(cfg["context"]), int(cfg["batch_size"]), cfg.get("match_targets", 0)
    return (max(1, round(batch * ref / k)) if ref else batch) * k


def ablation_table(scores: pd.DataFrame) -> pd.DataFrame:
    """Datasets as rows, variants as columns: 'mean ± std (n)' of the score."""
    if scores.empty:
        return pd.DataFrame()
    cell = scores.apply(
        lambda r: (
            f"{r.score_mean:.1f} ± {r.score_std:.1f} ({r.seeds})"
            if np.isfinite(r.score_std)
            else f"{r.score_mean:.1f} ({r.seeds})"
        ),
        axis=1,
    )
    wide = scores.assign(cell=cell).pivot_table(
        index="dataset", columns="label", values="cell", aggfunc="first"
    )
    wide.columns.name = None
    return wide.fillna("")


def comparison_table(
    curves: list[Curve], cost: pd.DataFrame, score_at: str | None = None
) -> pd.DataFrame:
    """Every pair of cells on one dataset at the headline target: A − B, paired by (target,
    reset seed) and bootstrapped over training seeds then pairs; the relative difference and
    the ratio of training throughput. Curves come ordered so that the newer method and the
    longer context are A ("ddt − dt", "dt K=20 − dt K=1", "dt − bc")."""
    sps = {(r.dataset, r.label): r.train_steps_per_s for r in cost.itertuples()}
    rows = []
    by_ds: dict[str, list[Curve]] = {}
    for c in curves:
        by_ds.setdefault(c.dataset, []).append(c)
    for ds, cs in by_ds.items():
        for i, a in enumerate(cs):
            for b in cs[i + 1 :]:
                ta, _ = headline_target(a, score_at)
                tb, _ = headline_target(b, score_at)
                d = difference(a.paired_episodes(ta), b.paired_episodes(tb))
                score_b = float(_at(b, tb).mean())
                sa, sb = sps.get((ds, a.label)), sps.get((ds, b.label))
                rows.append(
                    {
                        "dataset": ds,
                        "a": a.label,
                        "b": b.label,
                        "target": float(a.env.normalize(ta)),
                        "score_a": float(_at(a, ta).mean()),
                        "score_b": score_b,
                        **d.to_dict(),
                        "relative_diff": d.diff / abs(score_b) if score_b else float("nan"),
                        "train_speed_ratio": sa / sb if sa and sb else None,
                    }
                )
    cols = ["dataset", "a", "b", "target", "score_a", "score_b", *_DIFF]
    return pd.DataFrame(rows, columns=[*cols, "relative_diff", "train_speed_ratio"])


def per_seed_headline(curves: list[Curve], score_at: str | None) -> dict:
    """(dataset, label) -> the per-seed headline scores."""
    return {(c.dataset, c.label): _at(c, headline_target(c, score_at)[0]) for c in curves}


def aggregate_inputs(curves: list[Curve], score_at: str | None):
    """(runs × datasets) headline scores per label, over one set of datasets that every
    aggregated label has, with the same number of runs in each (the smallest count; the
    lowest seeds kept). Of the label sets "every label on at least n datasets", the one whose
    common datasets keep the most (dataset, label) cells is aggregated (ties: more datasets),
    so an ablation run on a few datasets only is left out of the aggregates rather than
    cutting them down to its datasets."""
    per = per_seed_headline(curves, score_at)
    has: dict[str, set[str]] = {}
    for ds, lb in per:
        has.setdefault(lb, set()).add(ds)
    datasets = sorted({ds for ds, _ in per})
    best: tuple[int, int, list[str], list[str]] = (0, 0, [], [])  # cells, datasets, …
    for n in sorted({len(d) for d in has.values()}):
        labels = sorted(lb for lb, d in has.items() if len(d) >= n)
        common = [ds for ds in datasets if all(ds in has[lb] for lb in labels)]
        best = max(best, (len(common) * len(labels), len(common), labels, common))
    _, _, labels, common = best
    notes = []
    if len(common) < len(datasets):
        left = sorted(set(datasets) - set(common))
        notes.append(f"datasets without every aggregated model left out: {', '.join(left)}")
    if len(labels) < len(has):
        left = sorted(set(has) - set(labels))
        notes.append(f"models on fewer datasets left out: {', '.join(left)}")
    if not common:
        return {}, [], notes + ["no dataset holds every model"]
    runs = min(len(per[(ds, lb)]) for ds in common for lb in labels)
    if any(len(per[(ds, lb)]) > runs for ds in common for lb in labels):
        notes.append(f"{runs} runs per dataset used for every model (the smallest count)")
    scores = {lb: np.stack([per[(ds, lb)][:runs] for ds in common], axis=1) for lb in labels}
    return scores, common, notes
