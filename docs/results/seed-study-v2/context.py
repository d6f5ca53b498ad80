"""Part 3 of seed-study-v2: DT's score and g* against its context length K.

    python docs/results/seed-study-v2/context.py REPORT_DIR [--figure OUT.png] > context.md

Reads REPORT/tables/{scores,boundaries}.csv of the grid's report. The curve is DT at
K ∈ {1, 5, 10, 20, 40}, exposure-matched: every K sees as many action targets per step as
K = 20 (`match_targets = 20`: batch 64 · 20 / K segments), so K = 20 is plain DT
("dt K=20") and every other K is "dt K=k (match_targets=20)". Prints, per dataset that has
any of them, the headline score (at the DT paper's target) and g* with their 95% intervals
at each K, and draws them. Claim 4 (K = 20 against K = 1, paired) is claims.py's; this is
the curve between them.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pandas as pd

_spec = importlib.util.spec_from_file_location("budget_v2", Path(__file__).with_name("budget.py"))
budget = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(budget)

KS = (1, 5, 10, 20, 40)
REFERENCE = 20  # the K whose targets per step every other K is matched to
LABEL = re.compile(r"^dt K=(?P<k>\d+)(?: \((?P<extra>.*)\))?$")


def context_of(label: str) -> int | None:
    """K of an exposure-matched DT cell (plain DT at the reference K), else None."""
    m = LABEL.match(label)
    if m is None:
        return None
    k = int(m["k"])
    want = None if k == REFERENCE else f"match_targets={REFERENCE}"
    return k if k in KS and m["extra"] == want else None


def context_rows(scores: pd.DataFrame, bounds: pd.DataFrame) -> pd.DataFrame:
    """One row per (dataset, K) of the curve: score and g* with their intervals."""
    b = bounds.set_index(["dataset", "label"])
    rows = []
    for r in scores.itertuples():
        k = context_of(r.label)
        if k is not None:
            rows.append(
                {
                    "dataset": r.dataset,
                    "model": "dt, exposure-matched",
                    "K": k,
                    **budget.point(r, b),
                }
            )
    cols = ["dataset", "model", "K", "seeds", "score", "score_low", "score_high"]
    cols += ["classification", "g_star", "g_low", "g_high"]
    out = pd.DataFrame(rows, columns=cols)
    # the curve is on the datasets that have more than the grid's K = 20 and K = 1
    keep = out.groupby("dataset").K.transform(lambda k: len(set(k) - {1, REFERENCE}) > 0)
    return out[keep.astype(bool)].sort_values(["dataset", "K"]).reset_index(drop=True)


def main(report: Path, fig: Path | None = None) -> str:
    tables = report / "tables"
    rows = context_rows(pd.read_csv(tables / "scores.csv"), pd.read_csv(tables / "boundaries.csv"))
    if rows.empty:
        return "No exposure-matched context cells (K = 5, 10, 40) in this report."
    lines = [
        "| dataset | K | seeds | score at the DT paper's target | class | g* |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows.itertuples():
        lines.append(
            f"| {r.dataset} | {r.K} | {r.seeds} | "
            f"{budget._ci(r.score, r.score_low, r.score_high)} | {r.classification or '–'} | "
            f"{budget._ci(r.g_star, r.g_low, r.g_high)} |"
        )
    missing = [
        f"{ds}: K = {', '.join(map(str, sorted(set(KS) - set(g.K))))}"
        for ds, g in rows.groupby("dataset")
        if set(KS) - set(g.K)
    ]
    if missing:
        lines += ["", f"Not in the report: {'; '.join(missing)}."]
    if fig is not None:
        budget.figure(rows, fig, x="K", xlabel="context length K (exposure-matched)")
    return "\n".join(lines)


if __name__ == "__main__":
    budget.cli(main, "context.py")
