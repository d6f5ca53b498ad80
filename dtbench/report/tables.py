"""Curves (one model on one dataset, pooled over training seeds) and the report's tables."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from dtbench.analysis.boundary import Boundary, analyze_curve
from dtbench.analysis.stats import seed_stats
from dtbench.envs import get_env
from dtbench.report.inputs import Inputs, Item
from dtbench.train.rundir import training_seconds


@dataclass
class Curve:
    items: list[Item]  # one per training seed, same targets

    @property
    def p(self) -> dict:
        return self.items[0].p

    @property
    def env(self):
        return get_env(self.p["env_id"])

    @property
    def dataset(self) -> str:
        return f"{self.env.name}-{self.p['dataset_level']}"

    @property
    def label(self) -> str:
        p = self.p
        extra = [
            v
            for v, default in ((p["timestep_embedding"], "lookup"), (p["residual"], "plain"))
            if v != default
        ]
        return f"{p['model']} K={p['context']}" + (f" ({', '.join(extra)})" if extra else "")

    @property
    def seeds(self) -> list[int]:
        return [it.p["train_seed"] for it in self.items]

    @property
    def targets(self) -> np.ndarray:
        return np.asarray(self.p["targets"], float)

    def episodes(self) -> pd.DataFrame:
        """All episodes with the training seed as `seed` (what the boundary bootstrap draws)."""
        return pd.concat(
            [it.sweep.episodes.assign(seed=it.p["train_seed"]) for it in self.items],
            ignore_index=True,
        )

    def per_seed_means(self) -> np.ndarray:
        """(seeds, targets) normalized mean achieved return."""
        return np.stack([it.sweep.table["normalized_mean"].to_numpy() for it in self.items])

    @property
    def score_target(self) -> float:
        """The DT paper's high target for the env when swept, else the highest target."""
        hi = self.env.dt_targets[0]
        t = self.targets
        return float(hi if np.isclose(t, hi).any() else t.max())

    def score_per_seed(self) -> np.ndarray:
        i = int(np.argmin(np.abs(self.targets - self.score_target)))
        return self.per_seed_means()[:, i]


def build_curves(inputs: Inputs) -> list[Curve]:
    groups: dict[tuple, list[Item]] = {}
    for it in inputs.items:
        groups.setdefault((it.dataset_key, it.variant), []).append(it)
    curves = []
    for items in groups.values():
        ref = items[0]
        keep = [ref]
        for it in items[1:]:
            if it.p["targets"] != ref.p["targets"] or (
                it.p["episodes_per_target"] != ref.p["episodes_per_target"]
            ):
                inputs.skipped.append((it.source, f"targets or episodes differ from {ref.source}"))
            elif it.p["train_seed"] in {k.p["train_seed"] for k in keep}:
                inputs.skipped.append(
                    (
                        it.source,
                        f"a second run with training seed {it.p['train_seed']} of the same cell",
                    )
                )
            else:
                keep.append(it)
        curves.append(Curve(sorted(keep, key=lambda i: i.p["train_seed"])))
    return sorted(curves, key=lambda c: (c.dataset, c.p["model"], c.p["context"], c.label))


def scores_table(curves: list[Curve]) -> pd.DataFrame:
    rows = []
    for c in curves:
        env = c.env
        best_raw = c.p["dataset_best_return"]
        per_seed = c.score_per_seed()
        m, sd, lo, hi = seed_stats(per_seed)
        raw = per_seed / 100.0 * (env.ref_max - env.ref_min) + env.ref_min
        own = 100.0 * (raw - env.ref_min) / (best_raw - env.ref_min)
        om, osd, _, _ = seed_stats(own)
        best_t = c.per_seed_means().mean(0)
        rows.append(
            {
                "dataset": c.dataset,
                "model": c.p["model"],
                "context": c.p["context"],
                "timestep_embedding": c.p["timestep_embedding"],
                "residual": c.p["residual"],
                "label": c.label,
                "seeds": len(c.items),
                "episodes_per_seed": c.p["episodes_per_target"],
                "score_target": c.score_target,
                "score_mean": m,
                "score_std": sd,
                "score_ci_low": lo,
                "score_ci_high": hi,
                "score_of_dataset_best_mean": om,
                "score_of_dataset_best_std": osd,
                "best_target_score": float(best_t.max()),
                "best_target": float(c.targets[int(np.argmax(best_t))]),
                "checkpoint": ", ".join(sorted({it.p["checkpoint"] for it in c.items})),
            }
        )
    return pd.DataFrame(rows)


def boundaries_table(curves: list[Curve], n_boot: int = 300) -> tuple[pd.DataFrame, dict]:
    rows, by_label = [], {}
    for c in curves:
        b: Boundary = analyze_curve(
            c.episodes(), c.env.ref_min, c.env.ref_max, c.p["dataset_best_return"], n_boot=n_boot
        )
        by_label[(c.dataset, c.label)] = b
        rows.append({"dataset": c.dataset, "label": c.label, **b.to_dict()})
    return pd.DataFrame(rows), by_label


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
        rows.append(
            {
                "dataset": c.dataset,
                "label": c.label,
                "parameters": params[0] if params else None,
                "train_steps_per_s": float(np.median(sps)) if sps else None,
                "train_wall_s_mean": float(np.mean(wall)) if wall else None,
                "eval_env_steps_per_s": float(np.median(eval_sps)) if eval_sps else None,
            }
        )
    return pd.DataFrame(rows)


def ablation_table(scores: pd.DataFrame) -> pd.DataFrame:
    """Datasets as rows, variants as columns: 'mean ± std (n)' of the score."""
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


# Which side of a pair comes first: the newer method, then the longer context, so that
# "ddt − dt", "dt K=20 − dt K=1" and "dt − bc" read as the seed papers state their claims.
_MODEL_ORDER = ("ddt", "dt", "bc")


def _pair_rank(c: Curve) -> tuple:
    m = c.p["model"]
    return (
        _MODEL_ORDER.index(m) if m in _MODEL_ORDER else len(_MODEL_ORDER),
        m,
        -c.p["context"],
        c.label,
    )


def comparison_table(curves: list[Curve], cost: pd.DataFrame) -> pd.DataFrame:
    """Every pair of models on one dataset: score difference A − B with a 95% Welch
    interval and Welch's t-test across training seeds, the relative difference, and the
    ratio of training throughput."""
    sps = {(r.dataset, r.label): r.train_steps_per_s for r in cost.itertuples()}
    rows = []
    by_ds: dict[str, list[Curve]] = {}
    for c in curves:
        by_ds.setdefault(c.dataset, []).append(c)
    for ds, cs in by_ds.items():
        cs = sorted(cs, key=_pair_rank)
        for i, a in enumerate(cs):
            for b in cs[i + 1 :]:
                xa, xb = a.score_per_seed(), b.score_per_seed()
                diff = float(xa.mean() - xb.mean())
                lo = hi = p = float("nan")
                if len(xa) > 1 and len(xb) > 1 and (xa.var() + xb.var()) > 0:
                    welch = stats.ttest_ind(xa, xb, equal_var=False)
                    ci = welch.confidence_interval(0.95)
                    lo, hi, p = float(ci.low), float(ci.high), float(welch.pvalue)
                sa, sb = sps.get((ds, a.label)), sps.get((ds, b.label))
                rows.append(
                    {
                        "dataset": ds,
                        "a": a.label,
                        "b": b.label,
                        "seeds_a": len(xa),
                        "seeds_b": len(xb),
                        "score_a": float(xa.mean()),
                        "score_b": float(xb.mean()),
                        "diff": diff,
                        "diff_ci_low": lo,
                        "diff_ci_high": hi,
                        "welch_p": p,
                        "relative_diff": diff / abs(float(xb.mean()))
                        if float(xb.mean()) != 0
                        else float("nan"),
                        "train_speed_ratio": sa / sb if sa and sb else None,
                    }
                )
    return pd.DataFrame(
        rows,
        columns=[
            "dataset",
            "a",
            "b",
            "seeds_a",
            "seeds_b",
            "score_a",
            "score_b",
            "diff",
            "diff_ci_low",
            "diff_ci_high",
            "welch_p",
            "relative_diff",
            "train_speed_ratio",
        ],
    )
