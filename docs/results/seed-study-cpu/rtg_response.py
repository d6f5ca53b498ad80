"""How far a trained model's actions move when it is asked a higher return.

    python docs/results/seed-study-cpu/rtg_response.py RUNS_DIR hopper-medium-replay [...]

For each run trained on the named dataset(s), the script takes the same 512 full-length
K-step windows of that dataset (fixed seed), rewrites their return-to-go so that the window
starts at a target c and then falls by the rewards the data collected (what the model
sees in an evaluation asked c), and records the last step's predicted action at each
target. Per target it prints, pooled over training seeds:

- Δa: the mean absolute change of the action components from those at the lowest target;
- sat: the share of action components at the tanh bound (|a| > 0.98);
- for DDT, |γ − 1| and |β|: the mean size of adaLN's scale and shift at that return (they
  are affine in the return-to-go, so they grow without bound beyond the training range).

It is a probe of the network, not a rollout: it says whether a target beyond the data
still changes what the model does, and by how much; the sweep says what that does to the
return. BC ignores the return: its Δa is 0 by construction (a check on the probe).
"""

from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from dtbench.data.format import load
from dtbench.data.sampler import SegmentSampler
from dtbench.envs import get_env
from dtbench.evaluate.policy import load_policy
from dtbench.train.rundir import read_run

TARGETS = tuple(range(0, 130, 10))  # normalized, the study's sweep grid
SATURATED = 0.98


def dataset_name(meta: dict) -> str:
    return f"{get_env(meta['dataset']['env_id']).name}-{meta['dataset']['level']}"


def runs_on(root: Path, dataset: str) -> list[Path]:
    """The finished, swept run folders under `root` trained on `dataset` (e.g.
    hopper-medium-replay): the runs the report and the claims use."""
    found = []
    done = (p for p in Path(root).iterdir() if (p / "sweep" / "sweep.json").is_file())
    for run in sorted(done):
        if dataset_name(read_run(run)) == dataset:
            found.append(run)
    return found


@lru_cache(maxsize=2)
def _dataset(path: str):
    """A dataset read once for all the runs (seeds, models) trained on it."""
    return load(path)


@torch.no_grad()
def response(run: Path, targets=TARGETS, windows: int = 512, seed: int = 0) -> pd.DataFrame:
    """One row per target: Δa from the lowest target, saturated share, adaLN's |γ−1|, |β|."""
    p = load_policy(run)
    env = get_env(p.env_id)
    t = _dataset(str(p.meta["dataset"]["path"]))
    k = p.config.model.context
    sampler = SegmentSampler(t, k, p.rtg_scale, p.state_mean, p.state_std, seed=seed)
    b = sampler.sample(4 * windows)
    full = b.mask.all(1).nonzero().squeeze(1)[:windows]  # windows that do not run off an episode
    states, actions, rtg, steps = (x[full] for x in (b.states, b.actions, b.rtg, b.timesteps))
    rows, base = [], None
    for target in targets:
        c = (env.ref_min + target / 100 * (env.ref_max - env.ref_min)) / p.rtg_scale
        r = rtg - rtg[:, :1] + c
        a = p.model.predict_last(states, actions, r, steps)
        base = a if base is None else base
        row = {
            "run": run.name,
            "model": f"{p.config.model.model} K={k}",
            "seed": p.config.seed,
            "target": float(target),
            "delta_a": float((a - base).abs().mean()),
            "saturated": float((a.abs() > SATURATED).float().mean()),
            "gamma_dev": np.nan,
            "beta": np.nan,
        }
        if p.config.model.model == "ddt":
            gamma, beta = p.model.norm.to_scale_shift(r[:, -1]).chunk(2, dim=-1)
            row["gamma_dev"] = float((gamma - 1).abs().mean())
            row["beta"] = float(beta.abs().mean())
        rows.append(row)
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame, dataset: str, best: float | None = None) -> str:
    """A table: targets down, models across, 'Δa / sat [/ |γ−1|]' means over seeds."""
    g = df.groupby(["model", "target"]).agg(
        delta_a=("delta_a", "mean"),
        saturated=("saturated", "mean"),
        gamma_dev=("gamma_dev", "mean"),
        seeds=("seed", "nunique"),
    )
    models = sorted(df.model.unique())
    seeds = ", ".join(f"{m} {g.loc[m].seeds.iloc[0]}" for m in models)
    head = f"### {dataset}: action change from the lowest target (seeds: {seeds})"
    if best is not None:
        head += f"; the dataset's best episode is {best:.1f} normalized"
    lines = [head, "", "| target | " + " | ".join(models) + " |", "|---" * (len(models) + 1) + "|"]
    for target in sorted(df.target.unique()):
        cells = []
        for m in models:
            r = g.loc[(m, target)]
            cell = f"Δa {r.delta_a:.2f}, sat {100 * r.saturated:.0f}%"
            if not np.isnan(r.gamma_dev):
                cell += f", \\|γ−1\\| {r.gamma_dev:.2f}"
            cells.append(cell)
        lines.append(f"| {target:.0f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        sys.exit(__doc__.strip().splitlines()[2].strip())
    torch.set_num_threads(1)
    root = Path(argv[0])
    out = []
    for dataset in argv[1:]:
        runs = runs_on(root, dataset)
        if not runs:
            sys.exit(f"no runs on {dataset} under {root}")
        df = pd.concat([response(r) for r in runs], ignore_index=True)
        meta = read_run(runs[0])["dataset"]
        best = get_env(meta["env_id"]).normalize(meta["return_max"])
        out.append(markdown(df, dataset, best))
    print("\n\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1:])
