"""The best checkpoint, reported apart from the final weights and labelled.

Papers that report "the best checkpoint" choose, per run, the weights that score highest on
the evaluation itself, which overstates them: the maximum of noisy scores. For runs that
kept weights along the way (`keep_checkpoints`, each swept), this table gives both:
- the best checkpoint as those papers pick it (per training seed, the highest mean headline
  score over its kept steps and its final weights; optimistic), and
- a held-out estimate of what picking a checkpoint gains: choose on the episodes with even
  reset seeds, score the choice on the odd ones, minus the final weights on the same odd
  episodes (the choice never sees the episodes that score it).
Every other table of the report uses the final weights (or one kept step, labelled).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from dtbench.analysis.stats import seed_stats
from dtbench.report.cells import Curve
from dtbench.report.inputs import Item


def _step(it: Item) -> int:
    c = it.p.get("checkpoint", "final")
    return int(it.p["train_steps"]) if c == "final" else int(str(c).split()[-1])


def _scores(it: Item, c: Curve, target: float) -> tuple[float, float, float]:
    """Mean normalized return at `target`: over all episodes, even and odd reset seeds."""
    e = it.sweep.episodes
    e = e[np.isclose(e["target"], target)]
    v = c.env.normalize(e["return"].to_numpy())
    even = (e["seed"].to_numpy() % 2) == 0
    part = [float(v[m].mean()) if m.any() else np.nan for m in (even, ~even)]
    return float(v.mean()), part[0], part[1]


def checkpoint_table(curves: list[Curve], score_at: str | None = None) -> pd.DataFrame:
    """One row per final-weights cell that has kept checkpoints swept at its targets."""
    from dtbench.report.tables import headline_target

    groups: dict[str, list[Curve]] = {}
    for c in curves:
        base = {k: v for k, v in c.config.items() if k != "weights"}
        key = json.dumps([c.items[0].dataset_key, base], sort_keys=True, default=str)
        groups.setdefault(key, []).append(c)
    rows = []
    for group in groups.values():
        finals = [c for c in group if "weights" not in c.config]
        if len(finals) != 1:
            continue
        final = finals[0]
        kept = [c for c in group if "weights" in c.config and c.p["targets"] == final.p["targets"]]
        if not kept:
            continue
        target, _ = headline_target(final, score_at)
        fin, best, steps, gains = [], [], [], []
        for it in final.items:
            seed = it.p["train_seed"]
            cands = [it] + [k for c in kept for k in c.items if k.p["train_seed"] == seed]
            cands.sort(key=_step)  # a tie goes to the earlier step
            s = np.array([_scores(k, final, target) for k in cands])  # (candidates, 3)
            i = int(np.argmax(s[:, 0]))
            f = cands.index(it)
            fin.append(s[f, 0])
            best.append(s[i, 0])
            steps.append(_step(cands[i]))
            if np.isfinite(s[:, 1]).all() and np.isfinite(s[:, 2]).all():
                j = int(np.argmax(s[:, 1]))
                gains.append(s[j, 2] - s[f, 2])
        fm, fsd, _, _ = seed_stats(np.array(fin))
        bm, bsd, _, _ = seed_stats(np.array(best))
        gm, _, glo, ghi = seed_stats(np.array(gains)) if gains else (np.nan,) * 4
        all_steps = sorted({_step(k) for c in [final, *kept] for k in c.items})
        rows.append(
            {
                "dataset": final.dataset,
                "label": final.label,
                "seeds": len(final.items),
                "checkpoints": ", ".join(f"{s:,}" for s in all_steps),
                "score_target": float(final.env.normalize(target)),
                "final_mean": fm,
                "final_std": fsd,
                "best_mean": bm,
                "best_std": bsd,
                "best_steps": ", ".join(f"{s:,}" for s in steps),
                "held_out_gain": gm,
                "held_out_ci_low": glo,
                "held_out_ci_high": ghi,
            }
        )
    return pd.DataFrame(rows)
