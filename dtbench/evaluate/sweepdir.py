"""The sweep directory, written and read without torch.

It holds `sweep.csv` (one row per target), `sweep.json` (protocol + rows), `sweep.md` (the
table to read) and `episodes.csv` (every episode, for later statistics). docs/sweeps.md
explains each column.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dtbench.analysis.stats import bootstrap_ci
from dtbench.envs import EnvInfo
from dtbench.errors import UserError
from dtbench.fsutil import atomic_path, check_out_path

# what a report reads from a sweep directory
PROTOCOL_KEYS = (
    "env_id",
    "dataset_level",
    "dataset_fingerprint",
    "model",
    "context",
    "train_seed",
    "checkpoint",
    "episodes_per_target",
    "targets",
    "precision",
)
ROW_COLUMNS = ("target", "return_mean", "normalized_mean", "episodes")
EPISODE_COLUMNS = ("target", "episode", "seed", "return")


@dataclass
class Sweep:
    protocol: dict[str, Any]
    table: pd.DataFrame  # one row per target
    episodes: pd.DataFrame  # one row per (target, episode)


def summarize(
    targets: np.ndarray,
    episode_targets: np.ndarray,
    returns: np.ndarray,
    lengths: np.ndarray,
    terminated: np.ndarray,
    env: EnvInfo,
    data_best: float,
    data_mean: float,
) -> pd.DataFrame:
    rows = []
    for tgt in targets:
        sel = episode_targets == tgt
        r = returns[sel]
        lo, hi = bootstrap_ci(r)
        rows.append(
            {
                "target": float(tgt),
                "target_normalized": float(env.normalize(tgt)),
                "return_mean": float(r.mean()),
                "return_std": float(r.std(ddof=1)) if len(r) > 1 else float("nan"),
                "return_ci_low": lo,
                "return_ci_high": hi,
                "normalized_mean": float(env.normalize(r.mean())),
                "normalized_ci_low": float(env.normalize(lo)),
                "normalized_ci_high": float(env.normalize(hi)),
                "length_mean": float(lengths[sel].mean()),
                "terminated_fraction": float(terminated[sel].mean()),
                "episodes": int(sel.sum()),
                "oracle": float(tgt),
                "dataset_best": data_best,
                "dataset_mean": data_mean,
            }
        )
    return pd.DataFrame(rows)


def _markdown(s: Sweep) -> str:
    p = s.protocol
    lines = [
        f"# RTG sweep: {p['model']} (K={p['context']}) on {p['env_id']} {p['dataset_level']}",
        "",
        # the run's name: the page stays true when the folder moves (sweep.json keeps the path)
        f"- run: `{Path(p['run']).name}` ({p['checkpoint']} weights, {p['train_steps']} steps, "
        f"train seed {p['train_seed']})",
        f"- protocol: {p['episodes_per_target']} episodes per target, reset seeds "
        f"{p['reset_seeds']}; {p['precision']} on {p['device']}",
        f"- normalized = 100 · (R − ({p['ref_min']:.1f})) / ({p['ref_max']:.1f} − "
        f"({p['ref_min']:.1f})), {p['ref_source']}",
        f"- dataset: best episode return {p['dataset_best_return']:.1f}, mean "
        f"{p['dataset_mean_return']:.1f}; oracle: achieved = target",
        f"- CI: {p['ci']}",
        "",
        "| target | target (norm.) | achieved mean ± std | 95% CI | normalized | mean length "
        "| episodes |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in s.table.itertuples():
        lines.append(
            f"| {r.target:.1f} | {r.target_normalized:.1f} | {r.return_mean:.1f} ± "
            f"{r.return_std:.1f} | [{r.return_ci_low:.1f}, {r.return_ci_high:.1f}] | "
            f"{r.normalized_mean:.1f} | {r.length_mean:.1f} | {r.episodes} |"
        )
    return "\n".join(lines) + "\n"


def write_sweep(s: Sweep, out: Path, force: bool = False) -> Path:
    """Write the sweep directory atomically (all four files appear together, or none)."""
    out = Path(out)
    check_out_path(out, force)
    with atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        s.table.to_csv(tmp / "sweep.csv", index=False)
        s.episodes.to_csv(tmp / "episodes.csv", index=False)
        doc = {"protocol": s.protocol, "rows": s.table.to_dict(orient="records")}
        (tmp / "sweep.json").write_text(json.dumps(doc, indent=2, allow_nan=True) + "\n")
        (tmp / "sweep.md").write_text(_markdown(s))
    return out


def read_sweep(path: Path) -> Sweep:
    """A sweep directory (or its sweep.json) written by `write_sweep`."""
    path = Path(path)
    d = path.parent if path.name == "sweep.json" else path
    if not (d / "sweep.json").is_file():
        raise UserError(f"{path} is not a sweep directory (no sweep.json)")
    try:
        doc = json.loads((d / "sweep.json").read_text())
        table = pd.DataFrame(doc["rows"])
        eps = pd.read_csv(d / "episodes.csv")
    except (
        json.JSONDecodeError,
        UnicodeDecodeError,
        KeyError,
        TypeError,
        FileNotFoundError,
        pd.errors.ParserError,
        pd.errors.EmptyDataError,
    ) as e:
        raise UserError(f"{d} holds a damaged sweep: {e}") from None
    missing = [k for k in PROTOCOL_KEYS if k not in doc.get("protocol", {})]
    missing += [c for c in ROW_COLUMNS if c not in table.columns]
    missing += [f"episodes.csv {c}" for c in EPISODE_COLUMNS if c not in eps.columns]
    if missing:
        raise UserError(f"{d} holds a damaged sweep: it lacks {', '.join(missing)}")
    return Sweep(doc["protocol"], table, eps)
