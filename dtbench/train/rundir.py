"""The run directory: everything needed to evaluate or resume a run (DESIGN.md "Run directory").

RUN/run.json           resolved config, dataset path and fingerprint, state mean/std,
                       RTG scale, package versions, status, final figures
RUN/metrics.csv        step, loss, lr, steps_per_s, elapsed_s (training seconds so far,
                       summed over the sessions of a resumed run)
RUN/checkpoint.pt      latest resumable state (loads with torch.load(weights_only=True))
RUN/model.safetensors  final weights
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dtbench.errors import UserError
from dtbench.train.config import TrainConfig

RUN_JSON = "run.json"
METRICS = "metrics.csv"
CHECKPOINT = "checkpoint.pt"
WEIGHTS = "model.safetensors"


def write_json(path: Path, obj: Any) -> None:
    """Atomic JSON write: a reader never sees a half-written file."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


def save_torch(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def file_fingerprint(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return "sha256:" + h.hexdigest()


def read_run(run: Path) -> dict[str, Any]:
    """run.json of a run directory, with one-line errors for what is not a run."""
    run = Path(run)
    if not run.exists():
        raise UserError(f"run directory {run} does not exist")
    if not (run / RUN_JSON).is_file():
        raise UserError(f"{run} is not a dtbench run directory (no {RUN_JSON})")
    try:
        meta = json.loads((run / RUN_JSON).read_text())
        TrainConfig.from_dict(meta["config"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise UserError(f"{run / RUN_JSON} is damaged: {e}") from None
    return meta


def read_metrics(run: Path) -> list[dict[str, float]]:
    """metrics.csv's rows as numbers ([] when the run has logged nothing yet)."""
    path = Path(run) / METRICS
    if not path.is_file():
        return []
    with open(path) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def training_seconds(rows: list[dict[str, float]]) -> float:
    """Wall seconds spent on the logged steps: the sum over rows of steps / (steps/s).
    Right for a run resumed any number of times (steps redone after a stop count once) and
    for runs whose elapsed_s restarted at each resume (dtbench before 2026-12-13)."""
    total, prev = 0.0, 0.0
    for r in rows:
        if r["steps_per_s"] > 0:
            total += (r["step"] - prev) / r["steps_per_s"]
        prev = r["step"]
    return total


@dataclass
class TrainedPolicy:
    """A trained model with the preprocessing it was trained with."""

    model: torch.nn.Module
    config: TrainConfig
    env_id: str
    state_mean: np.ndarray
    state_std: np.ndarray
    rtg_scale: float
    checkpoint: str  # which weights: "final" or "step N"
    meta: dict[str, Any]


def load_policy(run: Path, device: str = "cpu") -> TrainedPolicy:
    """The run's final weights, or its latest checkpoint when it has not finished."""
    from safetensors.torch import load_file

    from dtbench.models import build_model

    run = Path(run)
    meta = read_run(run)
    cfg = TrainConfig.from_dict(meta["config"])
    model = build_model(cfg.model)
    if (run / WEIGHTS).is_file():
        state, which = load_file(run / WEIGHTS), "final"
    elif (run / CHECKPOINT).is_file():
        ckpt = torch.load(run / CHECKPOINT, map_location="cpu", weights_only=True)
        state, which = ckpt["model"], f"step {ckpt['step']}"
    else:
        raise UserError(f"{run} has neither {WEIGHTS} nor {CHECKPOINT}: it holds no weights")
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise UserError(f"{run}: weights do not fit the saved config: {e}") from None
    model.to(device).eval()
    return TrainedPolicy(
        model=model,
        config=cfg,
        env_id=meta["dataset"]["env_id"],
        state_mean=np.asarray(meta["state_mean"], np.float32),
        state_std=np.asarray(meta["state_std"], np.float32),
        rtg_scale=float(meta["rtg_scale"]),
        checkpoint=which,
        meta=meta,
    )
