"""Which behaviour a model reproduces on medium-expert, target by target.

    python docs/results/seed-study-cpu/modes.py ~/.dtbench/studies/seed-study-cpu/runs

A medium-expert dataset holds two behaviours (docs/behavior.md): the shipped medium and
expert policies. A model trained on it can answer a target with an intermediate return, or
with one of the two behaviours, more often the expert one as the target grows; the mean
curve cannot tell these apart. This script splits every episode of each model's sweep on
the midpoint between the two policies' scores (from the env's shipped card.json: the
split is fixed by the data, not fitted to the results) and prints, per env, model and
target, the share of episodes on the expert side, pooled over training seeds, with the mean
normalized return of each side.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from dtbench.envs import get_env
from dtbench.report.cells import build_curves
from dtbench.report.inputs import collect_inputs

POLICIES = Path(__file__).parents[3] / "datasets" / "policies" / "v1"  # the set v1 used


def split_point(env_name: str) -> float:
    """Normalized midpoint between the shipped medium and expert policies' scores."""
    card = json.loads((POLICIES / env_name / "card.json").read_text())
    return (card["medium"]["normalized"] + card["expert"]["normalized"]) / 2


def modes(paths: list[Path], level: str = "medium-expert") -> pd.DataFrame:
    """One row per (env, model, target): episodes, expert share, each side's mean."""
    rows = []
    for c in build_curves(collect_inputs(paths)):
        if c.p["dataset_level"] != level:
            continue
        env = get_env(c.p["env_id"])
        cut = split_point(env.name)
        eps = c.episodes()
        y = env.normalize(eps["return"].to_numpy())
        for t in np.unique(eps["target"]):
            at = eps["target"].to_numpy() == t
            hi = y[at] >= cut
            rows.append(
                {
                    "env": env.name,
                    "model": c.label,
                    "target": float(env.normalize(t)),
                    "seeds": len(c.items),
                    "episodes": int(at.sum()),
                    "expert_share": float(hi.mean()),
                    "expert_side_mean": float(y[at][hi].mean()) if hi.any() else np.nan,
                    "medium_side_mean": float(y[at][~hi].mean()) if (~hi).any() else np.nan,
                    "split": cut,
                }
            )
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame) -> str:
    """Per env: targets as rows, models as columns, 'share (expert mean / medium mean)'."""

    def cell(r) -> str:
        def m(v):
            return "–" if pd.isna(v) else f"{v:.0f}"

        return f"{100 * r.expert_share:.0f}% ({m(r.expert_side_mean)} / {m(r.medium_side_mean)})"

    out = []
    for env, d in df.groupby("env"):
        models = sorted(d.model.unique())
        n = ", ".join(f"{m} {d[d.model == m].seeds.iloc[0]}" for m in models)
        out += [
            f"### {env}: share of episodes on the expert side (split at "
            f"{d.split.iloc[0]:.1f} normalized; seeds: {n})",
            "",
            "| target | " + " | ".join(models) + " |",
            "|---" * (len(models) + 1) + "|",
        ]
        for t, g in d.groupby("target"):
            by = {r.model: cell(r) for r in g.itertuples()}
            out.append(f"| {t:.0f} | " + " | ".join(by.get(m, "–") for m in models) + " |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: modes.py RUNS_OR_SWEEPS...")
    print(markdown(modes([Path(p) for p in sys.argv[1:]])))
