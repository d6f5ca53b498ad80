"""`dtbench report`: boundaries, comparison tables and plots, as Markdown and HTML."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dtbench.fsutil import atomic_path, check_out_path
from dtbench.provenance import command_line, utc_now
from dtbench.report.inputs import collect_inputs
from dtbench.report.plots import context_figure, loss_figure, response_figure
from dtbench.report.tables import (
    Curve,
    ablation_table,
    boundaries_table,
    build_curves,
    comparison_table,
    cost_table,
    scores_table,
)


@dataclass
class Report:
    curves: list[Curve]
    scores: pd.DataFrame
    ablations: pd.DataFrame
    boundaries: pd.DataFrame
    cost: pd.DataFrame
    comparisons: pd.DataFrame
    skipped: list[tuple[str, str]]
    protocol: list[str]
    by_label: dict  # (dataset, label) -> Boundary, for the figures


def _fmt(v, nd=1) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float | np.floating):
        return f"{v:,.{nd}f}"
    return str(v)


def _protocol(curves: list[Curve]) -> list[str]:
    ps = [it.p for c in curves for it in c.items]
    seeds = sorted({p["train_seed"] for p in ps})
    eps = sorted({p["episodes_per_target"] for p in ps})
    ckpt = sorted({p["checkpoint"] for p in ps})
    prec = sorted({p["precision"] for p in ps})
    n_t = sorted({len(p["targets"]) for p in ps})
    envs = sorted({c.env.env_id for c in curves})
    refs = "; ".join(
        f"{get.env_id} {get.ref_min:.1f} / {get.ref_max:.1f}"
        for get in sorted({c.env for c in curves}, key=lambda e: e.env_id)
    )
    return [
        f"Envs: {', '.join(envs)}. Training seeds: {', '.join(map(str, seeds))} "
        "(results pool these seeds).",
        f"Each model is evaluated at {', '.join(map(str, n_t))} targets × "
        f"{', '.join(map(str, eps))} episodes; episode e of every target resets with seed "
        "0+e, so all models start from the same states.",
        f"Weights: {', '.join(ckpt)} (the last checkpoint of each run, never the best).",
        f"Precision at evaluation: {', '.join(prec)}.",
        f"Normalized scores use D4RL's references (random / expert return): {refs} "
        "(d4rl/infos.py, gym v2 envs). 'Of dataset best' rescales so that 100 = the best "
        "episode of the training dataset.",
        "Score = normalized mean return at the DT paper's high target for the env (hopper "
        "3600, halfcheetah 12000, walker2d 5000) when swept, else at the highest target; "
        "mean ± std and a 95% t-interval across training seeds. 'Best target' is the best "
        "per-target mean: optimistic, since the target is chosen on the evaluation itself.",
    ]


def build(paths: list[Path], n_boot: int = 300) -> Report:
    inputs = collect_inputs(paths)
    curves = build_curves(inputs)
    scores = scores_table(curves)
    bounds, by_label = boundaries_table(curves, n_boot=n_boot)
    cost = cost_table(curves)
    return Report(
        curves,
        scores,
        ablation_table(scores),
        bounds,
        cost,
        comparison_table(curves, cost),
        inputs.skipped,
        _protocol(curves),
        by_label,
    )


def _md_table(df: pd.DataFrame, cols: dict[str, str], nd: int = 1) -> str:
    head = "| " + " | ".join(cols.values()) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(_fmt(r[c], nd) for c in cols) + " |" for _, r in df.iterrows()]
    return "\n".join([head, sep, *body])


SCORE_COLS = {
    "dataset": "dataset",
    "label": "model",
    "seeds": "seeds",
    "score_target": "score target",
    "score_mean": "score",
    "score_std": "± std",
    "score_ci_low": "CI low",
    "score_ci_high": "CI high",
    "score_of_dataset_best_mean": "of dataset best",
    "best_target_score": "best target",
    "best_target": "at target",
}
BOUND_COLS = {
    "dataset": "dataset",
    "label": "model",
    "classification": "class",
    "shape": "shape",
    "g_star": "g* (norm.)",
    "g_star_ci_low": "CI low",
    "g_star_ci_high": "CI high",
    "g_star_raw": "g* (raw)",
    "g_star_of_dataset_best": "g* / best",
    "controllable_low": "controllable from",
    "controllable_high": "to",
    "g_star_of_max_target": "g* / max target",
    "rising_slope": "slope to g*",
    "slope": "slope",
    "slope_ci_low": "slope CI low",
    "slope_ci_high": "slope CI high",
    "spearman": "Spearman ρ",
    "tracking_error": "tracking error",
    "r2": "R²",
}
COMPARE_COLS = {
    "dataset": "dataset",
    "a": "A",
    "b": "B",
    "score_a": "score A",
    "score_b": "score B",
    "diff": "A − B",
    "diff_ci_low": "CI low",
    "diff_ci_high": "CI high",
    "welch_p": "Welch p",
    "relative_diff": "(A − B) / B",
    "train_speed_ratio": "train speed A / B",
}
COST_COLS = {
    "dataset": "dataset",
    "label": "model",
    "parameters": "parameters",
    "train_steps_per_s": "train steps/s",
    "train_wall_s_mean": "train wall s",
    "eval_env_steps_per_s": "eval env-steps/s",
}


def _tables(r: Report) -> list[tuple[str, str, pd.DataFrame, dict[str, str], int]]:
    """(title, intro, table, columns to show, decimals) for each table of the report, the
    same for the Markdown and the HTML."""
    abl = r.ablations.reset_index()
    return [
        (
            "Scores",
            "Normalized score per dataset and model (see the protocol).",
            r.scores,
            SCORE_COLS,
            1,
        ),
        (
            "Ablations side by side",
            "Score, mean ± std over seeds (number of seeds).",
            abl,
            {c: c for c in abl.columns},
            1,
        ),
        (
            "Overfitting boundaries",
            "Class of each response curve and its boundary g*: the "
            "target beyond which the model stops following the request (docs/methods.md). "
            "Targets and g* in normalized units.",
            r.boundaries,
            BOUND_COLS,
            2,
        ),
        (
            "Comparisons",
            "Every pair of models on a dataset: the score difference A − B, a 95% Welch "
            "interval and Welch's t-test across training seeds (– with one seed), the "
            "difference relative to B, and the ratio of training steps/s.",
            r.comparisons,
            COMPARE_COLS,
            2,
        ),
        (
            "Cost",
            "Training throughput (median of the logged steps/s), wall time and "
            "evaluation throughput.",
            r.cost,
            COST_COLS,
            1,
        ),
    ]


def _markdown(r: Report, figures: list[str]) -> str:
    out = [
        "# dtbench report",
        "",
        f"Generated {utc_now()} by `{command_line()}`.",
        "",
        "## Protocol",
        "",
        *[f"- {line}" for line in r.protocol],
        "",
    ]
    for title, intro, df, cols, nd in _tables(r):
        out += [f"## {title}", "", intro, "", _md_table(df, cols, nd), ""]
    out += ["## Figures", ""]
    out += [f"![{f}](figures/{f}.png)" for f in figures]
    if r.skipped:
        out += ["", "## Skipped inputs", ""] + [f"- `{a}`: {b}" for a, b in r.skipped]
    return "\n".join(out) + "\n"


def _html(r: Report, fig_dir: Path, figures: list[str]) -> str:
    def table(df: pd.DataFrame, cols: dict[str, str], nd: int = 1) -> str:
        view = df[list(cols)].rename(columns=cols)
        view = view.map(lambda v: _fmt(v, nd))
        return view.to_html(index=False, escape=True, border=0, classes="t")

    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>dtbench report</title>",
        "<style>body{font:14px/1.45 system-ui,sans-serif;max-width:1200px;margin:2em auto;"
        "padding:0 1em;color:#222}table.t{border-collapse:collapse;margin:.6em 0 1.6em}"
        "table.t td,table.t th{border-bottom:1px solid #ddd;padding:3px 9px;text-align:right}"
        "table.t th{background:#f3f3f3}img{max-width:100%}code{background:#f3f3f3}</style>",
        "</head><body><h1>dtbench report</h1>",
        f"<p>Generated {html.escape(utc_now())} by <code>{html.escape(command_line())}</code>.</p>",
        "<h2>Protocol</h2><ul>",
        *[f"<li>{html.escape(line)}</li>" for line in r.protocol],
        "</ul>",
    ]
    for title, intro, df, cols, nd in _tables(r):
        parts += [f"<h2>{title}</h2><p>{html.escape(intro)}</p>", table(df, cols, nd)]
    parts.append("<h2>Figures</h2>")
    for f in figures:
        data = base64.b64encode((fig_dir / f"{f}.png").read_bytes()).decode()
        parts.append(f"<figure><img alt='{f}' src='data:image/png;base64,{data}'></figure>")
    if r.skipped:
        parts.append("<h2>Skipped inputs</h2><ul>")
        parts += [f"<li><code>{html.escape(a)}</code>: {html.escape(b)}</li>" for a, b in r.skipped]
        parts.append("</ul>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(r: Report, out: Path, force: bool = False) -> Path:
    """report.md, report.html (self-contained), tables/*.csv, figures/*.png|svg, atomically."""
    out = Path(out)
    check_out_path(out, force)
    with atomic_path(out) as tmp:
        (tmp / "tables").mkdir(parents=True)
        (tmp / "figures").mkdir()
        r.scores.to_csv(tmp / "tables" / "scores.csv", index=False)
        r.ablations.to_csv(tmp / "tables" / "ablations.csv")
        r.boundaries.to_csv(tmp / "tables" / "boundaries.csv", index=False)
        r.cost.to_csv(tmp / "tables" / "cost.csv", index=False)
        r.comparisons.to_csv(tmp / "tables" / "comparisons.csv", index=False)
        figs = []
        for paths in (
            response_figure(r.curves, r.by_label, tmp / "figures"),
            loss_figure(r.curves, tmp / "figures"),
            context_figure(r.scores, tmp / "figures"),
        ):
            if paths:
                figs.append(paths[0].stem)
        (tmp / "report.md").write_text(_markdown(r, figs))
        (tmp / "report.html").write_text(_html(r, tmp / "figures", figs))
    return out
