"""Part 1 of seed-study-v2: score and g* against training steps, and the budget they set.

    python docs/results/seed-study-v2/budget.py REPORT_DIR [--figure OUT.png] > budget.md

Reads REPORT/tables/{scores,boundaries}.csv of the `seed-study-v2-budget` study, whose
cells are each run's final weights (label "dt K=20") and its kept checkpoints ("dt K=20
(weights=step 3000)", ...). Prints, per model and dataset, the headline score (at the DT
paper's target) and g* with their 95% intervals at every budget, then the rule of README.md:
the budget is the smallest at which neither moves any more — from it on, for every model
and dataset, each next budget's interval contains this budget's estimate, for the score and
for g* (a quiet step followed by a move does not count; two
budgets without a boundary agree on g*; a boundary at one and not the other is a move). If
no budget below the largest qualifies, the largest is not shown to be enough, and that is
what is printed.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pandas as pd

STEP = re.compile(r"^(?P<base>.*?) \(weights=step (?P<step>\d+)\)$")


def point(r, bounds: pd.DataFrame) -> dict:
    """A scores.csv row's seeds, score and g* (from the boundaries indexed by dataset and
    label), with their intervals: one point of a curve."""
    key = (r.dataset, r.label)
    g = bounds.loc[key] if key in bounds.index else None
    return {
        "seeds": r.seeds,
        "score": r.score_mean,
        "score_low": r.score_ci_low,
        "score_high": r.score_ci_high,
        "classification": None if g is None else g.classification,
        "g_star": None if g is None else g.g_star,
        "g_low": None if g is None else g.g_star_ci_low,
        "g_high": None if g is None else g.g_star_ci_high,
    }


def budget_rows(scores: pd.DataFrame, bounds: pd.DataFrame, final_step: int) -> pd.DataFrame:
    """One row per (dataset, model label, steps): score and g* with their intervals."""
    b = bounds.set_index(["dataset", "label"])
    rows = []
    for r in scores.itertuples():
        m = STEP.match(r.label)
        base, step = (m["base"], int(m["step"])) if m else (r.label, final_step)
        rows.append({"dataset": r.dataset, "model": base, "steps": step, **point(r, b)})
    return pd.DataFrame(rows).sort_values(["dataset", "model", "steps"]).reset_index(drop=True)


def _inside(x, lo, hi) -> bool:
    return not (pd.isna(x) or pd.isna(lo) or pd.isna(hi)) and lo <= x <= hi


def moved(a, b) -> list[str]:
    """What moves from budget row a to the next budget's row b: "score", "g*", or none."""
    out = []
    if pd.isna(b.score_low):
        out.append("score (no interval: one seed)")
    elif not _inside(a.score, b.score_low, b.score_high):
        out.append("score")
    appears = pd.isna(a.g_star) != pd.isna(b.g_star)  # a boundary at one budget only
    if appears or not (pd.isna(a.g_star) or _inside(a.g_star, b.g_low, b.g_high)):
        out.append("g*")
    return out


def decide(rows: pd.DataFrame) -> tuple[int | None, list[str]]:
    """(the budget, or None when no budget below the largest holds; one line per budget)."""
    steps = sorted(rows.steps.unique())
    lines, budget = [], None
    for s, nxt in zip(steps[:-1], steps[1:], strict=True):
        moves = []
        for (ds, model), g in rows.groupby(["dataset", "model"]):
            here, there = g[g.steps == s], g[g.steps == nxt]
            if here.empty or there.empty:
                moves.append(f"{ds} {model}: not swept at both")
                continue
            what = moved(here.iloc[0], there.iloc[0])
            if what:
                moves.append(f"{ds} {model}: {' and '.join(what)}")
        if moves:
            lines.append(f"{s:,} → {nxt:,}: moves ({'; '.join(moves)})")
            budget = None  # a move after a quiet step: the estimates had not stopped moving
        else:
            lines.append(f"{s:,} → {nxt:,}: nothing moves")
            if budget is None:
                budget = s
    return budget, lines


def _ci(x, lo, hi, nd=1) -> str:
    if pd.isna(x):
        return "–"
    return f"{x:.{nd}f}" + ("" if pd.isna(lo) else f" [{lo:.{nd}f}, {hi:.{nd}f}]")


def figure(rows: pd.DataFrame, out: Path, x: str = "steps", xlabel: str = "training steps"):
    """Score (top) and g* (bottom) with their intervals against `x`, a panel per dataset and
    a line per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    datasets = sorted(rows.dataset.unique())
    fig, axes = plt.subplots(2, len(datasets), figsize=(5 * len(datasets), 7), squeeze=False)
    for j, ds in enumerate(datasets):
        for model, g in rows[rows.dataset == ds].groupby("model"):
            for i, (y, lo, hi, name) in enumerate(
                (("score", "score_low", "score_high", "score"), ("g_star", "g_low", "g_high", "g*"))
            ):
                ax = axes[i, j]
                yv = g[y].astype(float)
                ax.errorbar(
                    g[x],
                    yv,
                    yerr=[yv - g[lo].astype(float), g[hi].astype(float) - yv],
                    marker="o",
                    capsize=3,
                    label=model,
                )
                ax.set_xscale("log", base=2)
                ax.set_xlabel(xlabel)
                ax.set_ylabel(f"{name} (normalized)")
                ax.set_title(f"{ds}: {name}")
        axes[0, j].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(report: Path, final_step: int = 24_000, fig: Path | None = None) -> str:
    tables = report / "tables"
    rows = budget_rows(
        pd.read_csv(tables / "scores.csv"), pd.read_csv(tables / "boundaries.csv"), final_step
    )
    lines = [
        "| dataset | model | steps | seeds | score at the DT paper's target | class | g* |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows.itertuples():
        lines.append(
            f"| {r.dataset} | {r.model} | {r.steps:,} | {r.seeds} | "
            f"{_ci(r.score, r.score_low, r.score_high)} | {r.classification or '–'} | "
            f"{_ci(r.g_star, r.g_low, r.g_high)} |"
        )
    budget, why = decide(rows)
    lines += ["", *[f"- {w}" for w in why], ""]
    largest = int(rows.steps.max())
    if budget is None:
        lines.append(
            f"**Budget: not shown.** Some estimate still moves between the last two budgets; "
            f"{largest:,} steps is the largest run here and not shown to be enough."
        )
    else:
        lines.append(f"**Budget: {budget:,} steps** (the smallest after which nothing moves).")
    if fig is not None:
        figure(rows, fig)
    return "\n".join(lines)


def cli(main, script: str) -> None:
    """`script REPORT_DIR [--figure OUT.png]`: print main(REPORT_DIR, fig=OUT.png)."""
    args = sys.argv[1:]
    fig = None
    if "--figure" in args:
        i = args.index("--figure")
        fig = Path(args[i + 1]) if i + 1 < len(args) else None
        del args[i : i + 2]
        if fig is None:
            args = []  # --figure without its file: the usage line below
    if len(args) != 1:
        print(f"usage: {script} REPORT_DIR [--figure OUT.png]", file=sys.stderr)
        sys.exit(2)
    report_dir(args[0], script)
    print(main(Path(args[0]), fig=fig))


def report_dir(path: str, script: str) -> Path:
    """`path` as a dtbench report directory; exit 2 with one line if it is not one."""
    if not (Path(path) / "tables" / "scores.csv").is_file():
        print(f"{script}: {path} is not a dtbench report (no tables/scores.csv)", file=sys.stderr)
        sys.exit(2)
    return Path(path)


if __name__ == "__main__":
    cli(main, "budget.py")
