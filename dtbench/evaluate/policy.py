"""A trained model with the preprocessing it was trained with, loaded from its run."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dtbench.errors import UserError
from dtbench.train.checkpoint import load_weights, read_checkpoint
from dtbench.train.config import TrainConfig
from dtbench.train.rundir import (
    CHECKPOINT,
    WEIGHTS,
    kept_steps,
    kept_weights,
    read_run,
    run_config,
)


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


def load_policy(run: Path, device: str = "cpu", step: int | None = None) -> TrainedPolicy:
    """The run's final weights, or its latest checkpoint when it has not finished; with
    `step`, the weights kept at that step (`keep_checkpoints`)."""
    from dtbench.models import build_model

    run = Path(run)
    meta = read_run(run)
    cfg = run_config(meta)
    model = build_model(cfg.model, meta.get("model_source"))
    if step is not None:
        path = kept_weights(run, step)
        if not path.is_file():
            have = ", ".join(map(str, kept_steps(run))) or "none"
            raise UserError(f"{run} kept no weights at step {step} (kept steps: {have})")
        state, which = load_weights(path), f"step {step}"
    elif (run / WEIGHTS).is_file():
        state, which = load_weights(run / WEIGHTS), "final"
    elif (run / CHECKPOINT).is_file():
        ckpt = read_checkpoint(run / CHECKPOINT)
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
