"""Target-return sweeps: one trained model at many targets, E episodes each, one batched rollout.

The sweep directory holds `sweep.csv` (one row per target), `sweep.json` (protocol + rows),
`sweep.md` (the table to read) and `episodes.csv` (every episode, for later statistics).
docs/sweeps.md explains each column.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dtbench.analysis.stats import bootstrap_ci
from dtbench.envs import EnvInfo
from dtbench.errors import UserError
from dtbench.evaluate.rollout import check_env, run_slots
from dtbench.fsutil import atomic_path, check_out_path
from dtbench.provenance import command_line, package_versions, utc_now
from dtbench.train.rundir import TrainedPolicy, load_policy
from dtbench.train.trainer import pick_device, use_bf16

DEFAULT_GRID = 10
_NUM = r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"


def parse_targets(spec: str | None, env: EnvInfo, data_min: float, data_max: float) -> np.ndarray:
    """Raw target returns from SPEC.

    - `a,b,c`: explicit raw returns;
    - `start:stop:count`: `count` normalized scores from start to stop (D4RL references of the
      env: 0 = random, 1 = expert), turned into raw returns;
    - None: `DEFAULT_GRID` returns from the dataset's lowest to 1.2× its highest episode
      return, plus the DT paper's targets for the env.
    """
    if spec is None or spec.strip() == "":
        grid = np.linspace(data_min, 1.2 * data_max, DEFAULT_GRID)
        return np.unique(np.round(np.concatenate([grid, env.dt_targets]), 6))
    spec = spec.strip()
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3 or not all(re.fullmatch(_NUM, p.strip()) for p in parts):
            raise UserError(f"--targets '{spec}': a range is start:stop:count, e.g. 0:1.2:13")
        start, stop, count = float(parts[0]), float(parts[1]), float(parts[2])
        if count != int(count) or count < 1:
            raise UserError(f"--targets '{spec}': count must be a positive integer")
        norm = np.linspace(start, stop, int(count))
        return env.ref_min + norm * (env.ref_max - env.ref_min)
    items = [s.strip() for s in spec.split(",") if s.strip()]
    if not items or not all(re.fullmatch(_NUM, s) for s in items):
        raise UserError(f"--targets '{spec}': give returns like 3600,1800 or a range like 0:1.2:13")
    return np.array([float(s) for s in items])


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


def run_sweep(
    run: Path,
    targets: str | None = None,
    episodes: int = 10,
    seed: int = 0,
    device: str = "auto",
    bf16: str = "auto",
    max_steps: int | None = None,
    progress=None,
    policy: TrainedPolicy | None = None,
) -> Sweep:
    """Evaluate the run's model (final weights, else latest checkpoint) at every target.

    Episode e of every target resets with seed `seed + e`: all targets, and all models swept
    with the same seed, start from the same E initial states.
    """
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    dev = pick_device(device)
    policy = policy or load_policy(run, device="cpu")
    env = check_env(policy)
    data = policy.meta["dataset"]
    tgts = parse_targets(targets, env, data["return_min"], data["return_max"])
    slot_targets = np.repeat(tgts, episodes)
    slot_episode = np.tile(np.arange(episodes), len(tgts))
    slot_seeds = seed + slot_episode
    half = use_bf16(bf16, dev)
    t0 = time.perf_counter()
    res = run_slots(
        policy,
        slot_targets,
        slot_seeds,
        device=str(dev),
        bf16=half,
        max_steps=max_steps,
        progress=progress,
    )
    wall = time.perf_counter() - t0
    table = summarize(
        tgts,
        slot_targets,
        res.returns,
        res.lengths,
        res.terminated,
        env,
        data["return_max"],
        data["return_mean"],
    )
    eps = pd.DataFrame(
        {
            "target": slot_targets,
            "episode": slot_episode,
            "seed": slot_seeds,
            "return": res.returns,
            "normalized": env.normalize(res.returns),
            "length": res.lengths,
            "terminated": res.terminated,
        }
    )
    cfg = policy.config
    protocol = {
        "run": str(Path(run).resolve()),
        "model": cfg.model.model,
        "context": cfg.model.context,
        "timestep_embedding": cfg.model.timestep_embedding,
        "residual": cfg.model.residual,
        "train_seed": cfg.seed,
        "train_steps": policy.meta.get("steps_done", cfg.steps),
        "checkpoint": policy.checkpoint,
        "env_id": env.env_id,
        "dataset_level": data["level"],
        "dataset_fingerprint": data["fingerprint"],
        "dataset_best_return": data["return_max"],
        "dataset_mean_return": data["return_mean"],
        "targets_spec": targets or "default",
        "targets": [float(t) for t in tgts],
        "episodes_per_target": episodes,
        "reset_seeds": f"{seed}..{seed + episodes - 1} (episode e uses seed {seed}+e, "
        "the same for every target)",
        "ref_min": env.ref_min,
        "ref_max": env.ref_max,
        "ref_source": "D4RL d4rl/infos.py (gym v2 envs)",
        "max_episode_steps": max_steps or env.max_episode_steps,
        "precision": "bf16 weights" if half else "fp32",
        "device": str(dev),
        "engine": "batched (one forward per env step for all live slots)",
        "ci": "95% percentile bootstrap of the mean over episodes, 10,000 resamples, seed 0",
        "wall_s": wall,
        "env_steps": int(res.lengths.sum()),
        "env_steps_per_s": float(res.lengths.sum() / max(wall, 1e-9)),
        "created_at": utc_now(),
        "command_line": command_line(),
        "package_versions": package_versions(),
    }
    return Sweep(protocol, table, eps)


def _markdown(s: Sweep) -> str:
    p = s.protocol
    lines = [
        f"# RTG sweep: {p['model']} (K={p['context']}) on {p['env_id']} {p['dataset_level']}",
        "",
        f"- run: `{p['run']}` ({p['checkpoint']} weights, {p['train_steps']} steps, "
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
    except (json.JSONDecodeError, KeyError, FileNotFoundError, pd.errors.ParserError) as e:
        raise UserError(f"{d} holds a damaged sweep: {e}") from None
    return Sweep(doc["protocol"], table, eps)
