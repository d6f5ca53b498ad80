"""What the seed-study-v2 grid costs on this machine, from measured per-cell costs.

    python docs/results/seed-study-v2/cost.py [BUDGET ...]    # default 6000 12000 24000

Every cell of `dtbench/studies/seed-study-v2.toml` is costed at each budget: training steps
over its model's rate, plus its sweeps (the final weights and the two kept checkpoints).
Rates are core-rates measured on this 2-core machine with the other core busy:
- DT and DDT: part 1's own cells (budget/study.json, 24,000 steps each; mean train_s);
- BC: seed-study-cpu's cost table (report/tables/cost.csv, mean over its datasets);
- RvS 5.0× DT, EDT 0.95× DT, gated residuals 1/1.385 of DT (docs/benchmarks.md, seed
  001's 35–42% slower); DT K=1 exposure-matched, other K, sinusoidal: DT's rate (the same
  action targets a step; attention is no dearer at K ≤ 20);
- a sweep: part 1's mean sweep time per target-episode, ×2.56 for EDT (docs/benchmarks.md:
  one forward per candidate history length). hopper's episodes end early for weak
  policies, halfcheetah's never do, so the sweep figure is rough; sweeps are ≤ 15% of a cell.
Wall time: the core-hours over 2 (two cells at a time, one thread each).
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import pandas as pd

from dtbench.study.spec import load_study

HERE = Path(__file__).parent
PART1 = HERE / "budget" / "study.json"
V1_COST = HERE.parent / "seed-study-cpu" / "report" / "tables" / "cost.csv"
PART1_STEPS, PART1_SWEEPS, PART1_EPISODES, PART1_TARGETS = 24_000, 4, 10, 9


def rates() -> tuple[dict[str, float], float]:
    """Training steps/s per model kind, and sweep seconds per (target, episode)."""
    cells = json.loads(PART1.read_text())["cells"]
    done = {k: v for k, v in cells.items() if v.get("status") == "done"}

    def rate(model: str) -> float:
        ts = [v["train_s"] for k, v in done.items() if k.split("__")[1] == model]
        return PART1_STEPS / (sum(ts) / len(ts))

    dt = rate("dt")
    v1 = pd.read_csv(V1_COST)
    bc = float(v1[v1.label == "bc K=20"].train_steps_per_s.mean())
    sweep = [v["sweep_s"] for v in done.values() if "sweep_s" in v]
    per = sum(sweep) / len(sweep) / (PART1_SWEEPS * PART1_TARGETS * PART1_EPISODES)
    r = {"dt": dt, "ddt": rate("ddt"), "bc": bc, "rvs": 5.0 * dt, "edt": 0.95 * dt}
    r["gated"] = dt / 1.385
    return r, per


def kind(cell) -> str:
    variant = dict(cell.variant)
    if cell.model == "dt" and variant.get("residual") == "gated":
        return "gated"
    return cell.model


def main(budgets: list[int]) -> str:
    study = load_study("seed-study-v2")
    r, per = rates()
    targets = 9  # 0:120:7 plus the DT paper's two
    sweeps = 1 + len(study.overrides.get("keep_checkpoints", []))
    kinds = Counter(kind(c) for c in study.cells)
    lines = [
        f"rates (steps/s): {', '.join(f'{k} {v:.2f}' for k, v in r.items())}; "
        f"a sweep of {targets} targets × {study.episodes} episodes ≈ "
        f"{per * targets * study.episodes:.0f} s ({sweeps} a cell)",
        f"cells: {len(study.cells)} ({', '.join(f'{k} {n}' for k, n in kinds.items())})",
        "",
        "| budget (steps) | cells | core-hours | wall hours (2 cores) | hopper only (wall h) |",
        "|---|---|---|---|---|",
    ]
    for b in budgets:
        cost = {}
        for c in study.cells:
            k = kind(c)
            sweep = per * targets * study.episodes * sweeps * (2.56 if k == "edt" else 1.0)
            cost[c] = b / r[k] + sweep
        total = sum(cost.values()) / 3600
        hopper = sum(v for c, v in cost.items() if c.env == "hopper") / 3600
        lines.append(
            f"| {b:,} | {len(study.cells)} | {total:.0f} | {total / 2:.0f} | {hopper / 2:.0f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    args = sys.argv[1:] or ["6000", "12000", "24000"]
    if not all(a.isdigit() and int(a) > 0 for a in args):
        print("cost.py: budgets are positive step counts", file=sys.stderr)
        sys.exit(2)
    print(main([int(a) for a in args]))
