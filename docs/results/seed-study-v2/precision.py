"""bf16 autocast against fp32: the grid's cells beside the same cells trained in fp32.

    python docs/results/seed-study-v2/precision.py docs/results/seed-study-v2 > precision.md

Two controls, each a folder of cells trained and swept in fp32 (`runs/`), paired with the
grid cell of the same name in bf16 autocast (swept on bf16 weights): the same config, seed
and dataset, so the same initial weights and the same batches in the same order; only the
arithmetic differs.
- `precision/`: hopper-medium-replay, fp32 on an AVX2 EPYC against the grid's cells on an
  AMX Xeon;
- `precision-halfcheetah/`: halfcheetah's first cells, made in fp32 on an AVX-512 BF16 EPYC
  before bf16 "auto" turned bf16 on there, against the grid's bf16 cells of the same kind
  of machine.
Printed per control and per weights (final, step 6000, step 3000): the normalized score at
the report's headline target (the DT paper's high target for the env: hopper 3,600,
halfcheetah 12,000, walker2d 5,000) in both precisions and bf16 − fp32, paired by reset
seed, with a 95% bootstrap interval over the 20 episodes; beside it, for scale, the grid's
seed 1 − seed 0 of the same configuration in bf16 (paired the same way). Then the training
loss: bf16 / fp32 at the first logged step and at the last. Then, per control, the rule of
precision/README.md on the mean of the final weights' differences over its pairs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

CONTROLS = (
    ("precision", "hopper-medium-replay: fp32 on an AVX2 EPYC, bf16 on the AMX Xeon"),
    ("precision-halfcheetah", "halfcheetah: fp32 and bf16 on the same AVX-512 BF16 EPYC"),
)
TOLERANCE = 5.0  # normalized: dtbench.analysis.boundary's "no effect"
WEIGHTS = (("sweep", "final"), ("sweep-step6000", "step 6000"), ("sweep-step3000", "step 3000"))


def headline(cell: str) -> float:
    """The report's headline target for the cell's env: the DT paper's high target."""
    from dtbench.envs import get_env

    return max(get_env(cell.split("-")[0]).dt_targets)


def episodes(run: Path, folder: str) -> pd.Series:
    """Normalized return at the headline target, indexed by reset seed."""
    e = pd.read_csv(run / folder / "episodes.csv")
    e = e[np.isclose(e.target, headline(run.name))]
    return e.set_index("seed").normalized.sort_index()


def paired(a: pd.Series, b: pd.Series, n_boot: int = 10_000) -> tuple[float, float, float]:
    """mean(a − b) over the shared reset seeds, with a percentile bootstrap interval."""
    d = (a - b).dropna().to_numpy()
    rng = np.random.default_rng(0)
    means = d[rng.integers(0, len(d), (n_boot, len(d)))].mean(1)
    return float(d.mean()), *map(float, np.percentile(means, [2.5, 97.5]))


def loss(run: Path) -> pd.Series:
    return pd.read_csv(run / "metrics.csv").set_index("step").loss


def main(root: Path) -> str:
    out = []
    for folder, title in CONTROLS:
        if (root / folder / "runs").is_dir():
            out += [f"## {folder}/: {title}", "", *compare(root / "grid" / "runs", root / folder)]
            out.append("")
    return "\n".join(out).rstrip()


def compare(grid: Path, where: Path) -> list[str]:
    control = where / "runs"
    lines = [
        "| cell | weights | bf16 | fp32 | bf16 − fp32 [95%] | seed 1 − seed 0, bf16 [95%] |",
        "|---|---|---|---|---|---|",
    ]
    finals, losses = [], []
    for run in sorted(p for p in control.iterdir() if (p / "sweep" / "sweep.json").is_file()):
        twin = grid / run.name
        if not (twin / "sweep" / "sweep.json").is_file():
            continue
        meta = json.loads((run / "run.json").read_text())
        # runs made before run.json recorded the precision: bf16 = "off" is fp32 anywhere
        off = meta.get("config", {}).get("bf16") == "off"
        prec = meta.get("precision") or ("fp32" if off else None)
        if prec != "fp32":
            raise SystemExit(f"precision.py: {run} trained in {prec}, not fp32")
        seed = int(run.name.rsplit("seed", 1)[1])
        sibling = grid / run.name.replace(f"__seed{seed}", f"__seed{1 - seed}")
        for folder, label in WEIGHTS:
            a, b = episodes(twin, folder), episodes(run, folder)
            d = paired(a, b)
            if sibling.is_dir() and (sibling / folder / "episodes.csv").is_file():
                s = episodes(sibling, folder)
                s_d = paired(s, a) if seed == 0 else paired(a, s)
                spread = f"{s_d[0]:+.1f} [{s_d[1]:+.1f}, {s_d[2]:+.1f}]"
            else:
                spread = "–"
            lines.append(
                f"| {run.name} | {label} | {a.mean():.1f} | {b.mean():.1f} | "
                f"{d[0]:+.1f} [{d[1]:+.1f}, {d[2]:+.1f}] | {spread} |"
            )
            if folder == "sweep":
                finals.append(d[0])
        la, lb = loss(twin), loss(run)
        first, last = la.index.min(), la.index.max()
        losses.append(
            f"| {run.name} | {la[first]:.4f} / {lb[first]:.4f} | {la[last]:.4f} / {lb[last]:.4f} |"
        )
    lines += [
        "",
        "| cell | loss bf16 / fp32, first logged step | at the last step |",
        "|---|---|---|",
        *losses,
    ]
    if len(finals) >= 2:
        m, se = float(np.mean(finals)), float(np.std(finals, ddof=1) / np.sqrt(len(finals)))
        t = stats.t.ppf(0.975, len(finals) - 1)
        lo, hi = m - t * se, m + t * se
        if lo > -TOLERANCE and hi < TOLERANCE:
            verdict = "interchangeable"
        elif lo >= TOLERANCE or hi <= -TOLERANCE:
            verdict = "not interchangeable"
        else:
            verdict = "not shown"
        lines += [
            "",
            f"Mean bf16 − fp32 over {len(finals)} pairs, final weights: {m:+.1f} "
            f"[{lo:+.1f}, {hi:+.1f}] (t over pairs): **{verdict}** (rule: precision/README.md).",
        ]
    else:
        lines += ["", f"{len(finals)} pair(s) with a swept grid twin so far: no verdict."]
    return lines


if __name__ == "__main__":
    if len(sys.argv) != 2 or not (Path(sys.argv[1]) / "precision" / "runs").is_dir():
        print("usage: precision.py docs/results/seed-study-v2", file=sys.stderr)
        sys.exit(2)
    print(main(Path(sys.argv[1])))
