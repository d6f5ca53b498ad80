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
from dtbench.report.cells import Curve, build_curves
from dtbench.report.checkpoints import checkpoint_table
from dtbench.report.columns import (
    AGG_COLS,
    BEST_COLS,
    BOUND_COLS,
    COMPARE_COLS,
    COST_COLS,
    IMPROVE_COLS,
    SCORE_COLS,
    TWIN_COLS,
)
from dtbench.report.inputs import collect_inputs
from dtbench.report.plots import context_figure, loss_figure, response_figure
from dtbench.report.tables import (
    ablation_table,
    aggregate_inputs,
    boundaries_table,
    comparison_table,
    cost_table,
    scores_table,
    twins_table,
)


@dataclass
class Report:
    curves: list[Curve]
    scores: pd.DataFrame
    ablations: pd.DataFrame
    boundaries: pd.DataFrame
    twins: pd.DataFrame
    cost: pd.DataFrame
    checkpoints: pd.DataFrame
    comparisons: pd.DataFrame
    aggregates: pd.DataFrame
    improvement: pd.DataFrame
    aggregate_scores: dict  # label -> (runs × datasets), what rliable saw
    skipped: list[tuple[str, str]]
    protocol: list[str]
    by_label: dict  # (dataset, label) -> Boundary, for the figures


def _fmt(v, nd=1) -> str:
    if v is None or (isinstance(v, float | np.floating) and not np.isfinite(v)):
        return "–"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, float | np.floating):
        return f"{v:,.{nd}f}"
    if isinstance(v, int | np.integer):
        return f"{v:,}"
    if isinstance(v, str) and v.lower() == "nan":
        return "–"
    return str(v)


def _precision_line(curves: list[Curve], prec: list[str]) -> str:
    """The precisions the sweeps ran in: by env when envs differ, how many bf16 sweeps ran on
    emulated bf16 matmuls and on which datasets, and every cell whose seeds ran in more than
    one precision (its seeds pool as one configuration's all the same)."""
    by_env: dict[str, set] = {}
    for c in curves:
        by_env.setdefault(c.env.name, set()).update(it.p["precision"] for it in c.items)
    line = f"Precision at evaluation: {', '.join(prec)}"
    if len(prec) > 1 and all(len(v) == 1 for v in by_env.values()):
        line += " (" + "; ".join(f"{e}: {next(iter(v))}" for e, v in sorted(by_env.items())) + ")"
    emulated = [c for c in curves for it in c.items if it.p.get("bf16_kernels") == "emulated"]
    if emulated:  # bf16 on a CPU without bf16 hardware (dtbench.device.bf16_kernels)
        where = sorted({c.dataset for c in emulated})
        line += (
            f"; {len(emulated)} of the bf16 sweeps on emulated bf16 matmuls (a CPU without "
            f"bf16 hardware: {', '.join(where[:5])}" + (" and more" if len(where) > 5 else "") + ")"
        )
    mixed = [c for c in curves if len({it.p["precision"] for it in c.items}) > 1]
    if mixed:
        names = [f"{c.dataset} {c.label or c.model}" for c in mixed]
        line += (
            f". Seeds of one cell at more than one precision, pooled: {', '.join(names[:5])}"
            + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        )
    return line + "."


def _protocol(curves: list[Curve], score_at: str | None, agg_notes: list[str]) -> list[str]:
    from dtbench.analysis.boundary import MIN_EPISODES, MIN_TARGETS, TOLERANCE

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
    headline = (
        "the DT paper's high target for the env (hopper 3600, halfcheetah 12000, walker2d "
        "5000) when swept, else the highest target"
        if score_at is None
        else f"--score-at {score_at}"
    )
    return [
        f"Envs: {', '.join(envs)}. Training seeds: {', '.join(map(str, seeds))}. A cell is one "
        "whole training config (run.json, less the seed): runs pool only when nothing else "
        "differs; labels name what differs between cells.",
        f"Each model is evaluated at {', '.join(map(str, n_t))} targets × "
        f"{', '.join(map(str, eps))} episodes; episode e of every target resets with seed "
        "0+e, so all models start from the same states.",
        f"Weights: {', '.join(ckpt)} (a run's final weights, or a step it kept, labelled; "
        "the best checkpoint only in its own table, chosen per seed on the evaluation itself "
        "and, apart, on held-out episodes).",
        _precision_line(curves, prec),
        f"Normalized scores use D4RL's references (random / expert return): {refs} "
        "(d4rl/infos.py, gym v2 envs). 'Of dataset best' rescales so that 100 = the best "
        "episode of the training dataset.",
        f"Headline score = normalized mean return at {headline}; mean ± std and a 95% "
        "t-interval across training seeds. The scores table also gives the DT paper's two "
        "targets, the target at the dataset's best return and the best target; the last is "
        "selected after the fact on the evaluation itself (optimistic).",
        f"Classes: a curve's rise over the targets gets a 95% hierarchical-bootstrap CI; "
        f"'ignores' needs it inside ±{TOLERANCE:g} normalized points, 'cannot tell' when "
        f"the data's best is within {TOLERANCE:g} of its mean or the CI is too wide; sweeps "
        f"under {MIN_TARGETS} targets or {MIN_EPISODES} episodes a target get 'too few "
        "points' (docs/methods.md).",
        "Comparisons pair episodes by (target, reset seed) and bootstrap over training seeds, "
        "then pairs; each row states its seeds, pairs and method.",
        "Aggregates across datasets: rliable's stratified bootstrap (IQM, mean, median, "
        "optimality gap below 100, probability of improvement)"
        + (f"; {'; '.join(agg_notes)}" if agg_notes else "")
        + ".",
    ]


def build(
    paths: list[Path], n_boot: int = 300, score_at: str | None = None, agg_reps: int | None = None
) -> Report:
    """The report of `paths`; `agg_reps`: rliable's resamples (default its module's REPS)."""
    from dtbench.analysis.aggregate import REPS, aggregate_table, improvement_table

    reps = agg_reps or REPS

    inputs = collect_inputs(paths)
    curves = build_curves(inputs)
    scores = scores_table(curves, score_at)
    bounds, by_label = boundaries_table(curves, n_boot=n_boot)
    cost = cost_table(curves)
    agg_scores, _, notes = aggregate_inputs(curves, score_at)
    many = len(agg_scores) and next(iter(agg_scores.values())).shape[1] > 1
    return Report(
        curves,
        scores,
        ablation_table(scores),
        bounds,
        twins_table(curves),
        cost,
        checkpoint_table(curves, score_at),
        comparison_table(curves, cost, score_at),
        aggregate_table(agg_scores, reps) if many else pd.DataFrame(),
        improvement_table(agg_scores, reps) if many else pd.DataFrame(),
        agg_scores if many else {},
        inputs.skipped,
        _protocol(curves, score_at, notes if many else [*notes, "one dataset: no aggregates"]),
        by_label,
    )


def _md_table(df: pd.DataFrame, cols: dict[str, str], nd: int = 1) -> str:
    head = "| " + " | ".join(cols.values()) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(_fmt(r[c], nd) for c in cols) + " |" for _, r in df.iterrows()]
    return "\n".join([head, sep, *body])


def _tables(r: Report) -> list[tuple[str, str, pd.DataFrame, dict[str, str], int, str]]:
    """(title, intro, table, columns to show, decimals, why it may be empty) for each table
    of the report, the same for the Markdown and the HTML."""
    abl = r.ablations.reset_index()
    methods = sorted(set(r.comparisons.get("method", [])) | set(r.twins.get("method", [])))
    how = f" Method: {'; '.join(methods)}." if methods else ""
    return [
        (
            "Scores",
            "Normalized score per dataset and model at the headline target, and at each "
            "declared score point (see the protocol).",
            r.scores,
            SCORE_COLS,
            1,
            "no sweeps",
        ),
        (
            "Ablations side by side",
            "Headline score, mean ± std over seeds (number of seeds).",
            abl,
            {c: c for c in abl.columns},
            1,
            "no sweeps",
        ),
        (
            "Overfitting boundaries",
            "Class of each response curve (a test of 'the target changes nothing': the rise "
            "over the targets and its CI), and its boundary g*: the target beyond which the "
            "model stops following the request (docs/methods.md). Normalized units.",
            r.boundaries,
            BOUND_COLS,
            2,
            "no sweeps",
        ),
        (
            "Conditioned against unconditioned",
            "Each return-conditioned model minus its twin (bc with the same network and "
            "schedule) at every target: what conditioning on the return adds." + how,
            r.twins,
            TWIN_COLS,
            2,
            "no bc run with the same network as a conditioned model",
        ),
        (
            "Best checkpoint",
            "For runs that kept and swept weights along the way (keep_checkpoints): the final "
            "weights' headline score beside the best checkpoint's, chosen per seed on the "
            "evaluation itself as papers that report it do (optimistic: the maximum of noisy "
            "scores), and the held-out gain: the checkpoint chosen on the episodes with even "
            "reset seeds, scored on the odd ones, minus the final weights on those same odd "
            "episodes (mean and 95% t-interval across seeds).",
            r.checkpoints,
            BEST_COLS,
            1,
            "no run kept and swept checkpoints",
        ),
        (
            "Comparisons",
            "Every pair of models on a dataset at the headline target: A − B with a 95% "
            "interval and p, paired by initial state; (A − B) / B and the ratio of training "
            "steps/s." + how,
            r.comparisons,
            COMPARE_COLS,
            2,
            "one model per dataset",
        ),
        (
            "Aggregates across datasets",
            "rliable's IQM, mean, median and optimality gap (below 100) of the headline "
            "scores with 95% stratified-bootstrap intervals.",
            r.aggregates,
            AGG_COLS,
            1,
            "fewer than two datasets that every model has",
        ),
        (
            "Probability of improvement",
            "P(X > Y): the chance that a run of X scores above a run of Y on a random "
            "dataset (rliable), with 95% intervals.",
            r.improvement,
            IMPROVE_COLS,
            2,
            "fewer than two models, or fewer than two datasets that every model has",
        ),
        (
            "Cost",
            "Training throughput (median of the logged steps/s), wall time, the action targets "
            "a step trains on (batch × K) and in the whole run, and evaluation throughput.",
            r.cost,
            COST_COLS,
            1,
            "no runs found",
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
    for title, intro, df, cols, nd, empty in _tables(r):
        body = _md_table(df, cols, nd) if len(df) else f"*Empty: {empty}.*"
        out += [f"## {title}", "", intro, "", body, ""]
    out += ["## Figures", ""]
    out += [f"![{f}](figures/{f}.png)" for f in figures]
    if r.skipped:
        out += ["", "## Skipped inputs", ""] + [f"- `{a}`: {b}" for a, b in r.skipped]
    return "\n".join(out) + "\n"


def _html(r: Report, fig_dir: Path, figures: list[str]) -> str:
    def table(df: pd.DataFrame, cols: dict[str, str], nd: int = 1) -> str:
        view = df[list(cols)].rename(columns=cols).astype(object)
        view = view.map(lambda v: _fmt(v, nd))
        return view.to_html(index=False, escape=True, border=0, classes="t")

    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>dtbench report</title>",
        "<style>body{font:14px/1.45 system-ui,sans-serif;max-width:1200px;margin:2em auto;"
        "padding:0 1em;color:#222}.scroll{overflow-x:auto;margin:.6em 0 1.6em}"
        "table.t{border-collapse:collapse;white-space:nowrap}"
        "table.t td,table.t th{border-bottom:1px solid #ddd;padding:3px 9px;text-align:right}"
        "table.t th{background:#f3f3f3}img{max-width:100%}code{background:#f3f3f3}"
        ".empty{color:#777;font-style:italic}</style>",
        "</head><body><h1>dtbench report</h1>",
        f"<p>Generated {html.escape(utc_now())} by <code>{html.escape(command_line())}</code>.</p>",
        "<h2>Protocol</h2><ul>",
        *[f"<li>{html.escape(line)}</li>" for line in r.protocol],
        "</ul>",
    ]
    for title, intro, df, cols, nd, empty in _tables(r):
        parts.append(f"<h2>{title}</h2><p>{html.escape(intro)}</p>")
        if len(df):
            parts.append(f"<div class='scroll'>{table(df, cols, nd)}</div>")
        else:
            parts.append(f"<p class='empty'>Empty: {html.escape(empty)}.</p>")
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


TABLE_FILES = (
    "scores",
    "ablations",
    "boundaries",
    "twins",
    "checkpoints",
    "comparisons",
    "aggregates",
    "improvement",
    "cost",
)


def write_report(r: Report, out: Path, force: bool = False) -> Path:
    """report.md, report.html (self-contained), tables/*.csv, figures/*.png|svg, atomically."""
    from dtbench.analysis.aggregate import profile_figure

    out = Path(out)
    check_out_path(out, force)
    with atomic_path(out) as tmp:
        (tmp / "tables").mkdir(parents=True)
        (tmp / "figures").mkdir()
        for name in TABLE_FILES:
            df = getattr(r, name)
            df.to_csv(tmp / "tables" / f"{name}.csv", index=name == "ablations")
        figs = []
        for paths in (
            response_figure(r.curves, r.by_label, tmp / "figures"),
            loss_figure(r.curves, tmp / "figures"),
            context_figure(r.curves, r.scores, tmp / "figures"),
            profile_figure(r.aggregate_scores, tmp / "figures") if r.aggregate_scores else [],
        ):
            if paths:
                figs.append(paths[0].stem)
        (tmp / "report.md").write_text(_markdown(r, figs))
        (tmp / "report.html").write_text(_html(r, tmp / "figures", figs))
    return out
