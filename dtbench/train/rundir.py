"""The run directory, read without torch: everything needed to evaluate or resume a run.

RUN/run.json           resolved config, dataset path and fingerprint, state mean/std,
                       RTG scale, package versions, status, final figures
RUN/metrics.csv        step, loss, lr, steps_per_s, elapsed_s (training seconds so far,
                       summed over the sessions of a resumed run)
RUN/checkpoint.pt      latest resumable state (loads with torch.load(weights_only=True))
RUN/model.safetensors  final weights

`read_run` validates run.json as `data.format.load` validates a dataset, so a damaged
file is named as such instead of surfacing later as a shape error or a non-finite action.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from dtbench.errors import UserError
from dtbench.fsutil import file_sha256
from dtbench.train.config import TrainConfig

RUN_JSON = "run.json"
METRICS = "metrics.csv"
CHECKPOINT = "checkpoint.pt"
WEIGHTS = "model.safetensors"
KEPT = "checkpoints"  # RUN/checkpoints/step_NNNNNNNN.safetensors: the keep_checkpoints steps


def kept_weights(run: Path, step: int) -> Path:
    return Path(run) / KEPT / f"step_{step:08d}.safetensors"


def kept_steps(run: Path) -> list[int]:
    folder = Path(run) / KEPT
    return (
        sorted(int(p.stem[5:]) for p in folder.glob("step_*.safetensors"))
        if folder.is_dir()
        else []
    )


DATASET_KEYS = ("env_id", "level", "fingerprint", "return_min", "return_max", "return_mean")


def file_fingerprint(path: Path) -> str:
    """The hash of a dataset file's bytes: how runs before 2026-12-17 recorded their data.
    It changes when the same data are collected again (the file holds the collection time)."""
    return "sha256:" + file_sha256(path)


def content_fingerprint(data) -> str:
    """The identity of what a model trains on: env, level and the transition arrays (as
    loaded, so a compact file and a full one agree), not the attributes. The same policies,
    seed and simulator collect the same data on any day and any machine of the same kind
    (not across processors, measured on hopper between an AMD EPYC and an AMX Xeon; a study
    refuses to pool such data: dtbench.study.consistency): one fingerprint, so a study
    resumed on a fresh machine keeps its runs in one group."""
    import hashlib

    import numpy as np

    h = hashlib.sha256(f"{data.env_id}|{data.level}".encode())
    for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
        a = np.ascontiguousarray(getattr(data, key))
        h.update(f"|{key}:{a.dtype.str}:{a.shape}|".encode())
        h.update(a.tobytes())
    return "content:" + h.hexdigest()


def same_dataset(recorded: str, path: Path, data) -> bool:
    """Whether `data` (loaded from `path`) is the dataset a run recorded `recorded` for;
    runs recorded before content fingerprints hold a file hash."""
    if recorded.startswith("sha256:"):
        return file_fingerprint(path) == recorded
    return content_fingerprint(data) == recorded


def _finite(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def check_meta(meta: dict[str, Any], cfg: TrainConfig) -> str | None:
    """What is wrong with a run.json's contents, or None."""
    obs_dim = cfg.model.obs_dim
    for key in ("state_mean", "state_std"):
        v = meta.get(key)
        if not isinstance(v, list) or len(v) != obs_dim:
            n = len(v) if isinstance(v, list) else "no"
            return f"{key} has {n} values but the model's obs_dim is {obs_dim}"
        if not all(_finite(x) for x in v):
            return f"{key} holds a value that is not a finite number"
    if not all(x > 0 for x in meta["state_std"]):
        return "state_std holds a value <= 0 (states are divided by it)"
    if not (_finite(meta.get("rtg_scale")) and meta["rtg_scale"] > 0):
        return f"rtg_scale must be a number > 0, got {meta.get('rtg_scale')!r}"
    data = meta.get("dataset")
    if not isinstance(data, dict):
        return "no dataset record"
    missing = [k for k in DATASET_KEYS if k not in data]
    if missing:
        return f"the dataset record lacks {', '.join(missing)}"
    if not all(_finite(data[k]) for k in ("return_min", "return_max", "return_mean")):
        return "the dataset's returns are not finite numbers"
    return None


def precisions(meta: dict[str, Any]) -> list[str]:
    """Every precision a run trained in, in order (run.json `precision`, then each change a
    resume on another kind of machine made); [] for a run made before dtbench recorded it."""
    first = meta.get("precision")
    return ([first] if first else []) + [c["precision"] for c in meta.get("precision_changes", [])]


def bf16_kernels_of(meta: dict[str, Any]) -> list[str | None]:
    """The bf16 kernels a run trained on, in order with `precisions` (run.json
    `bf16_kernels`, then each change's; None where none is recorded: fp32, or a bf16 run made
    before dtbench recorded them, which ran on native ones)."""
    return [meta.get("bf16_kernels")] + [
        c.get("bf16_kernels") for c in meta.get("precision_changes", [])
    ]


def read_run(run: Path) -> dict[str, Any]:
    """run.json of a run directory, validated; one-line errors for what is not a run."""
    run = Path(run)
    if not run.exists():
        raise UserError(f"run directory {run} does not exist")
    if not (run / RUN_JSON).is_file():
        raise UserError(f"{run} is not a dtbench run directory (no {RUN_JSON})")
    try:
        meta = json.loads((run / RUN_JSON).read_text())
        cfg = TrainConfig.from_dict(meta["config"])
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as e:
        raise UserError(f"{run / RUN_JSON} is damaged: {e}") from None
    problem = check_meta(meta, cfg)
    if problem:
        raise UserError(f"{run / RUN_JSON} is damaged: {problem}")
    return meta


def run_config(meta: dict[str, Any]) -> TrainConfig:
    return TrainConfig.from_dict(meta["config"])


def read_metrics(run: Path) -> list[dict[str, float]]:
    """metrics.csv's rows as numbers ([] when the run has logged nothing yet)."""
    path = Path(run) / METRICS
    if not path.is_file():
        return []
    try:
        with open(path) as f:
            return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    except (ValueError, TypeError) as e:
        raise UserError(f"{path} is damaged: {e}") from None


def training_seconds(rows: list[dict[str, float]]) -> float:
    """Wall seconds spent on the logged steps: the sum over rows of steps / (steps/s), which
    counts steps redone after a resume once."""
    total, prev = 0.0, 0.0
    for r in rows:
        if r["steps_per_s"] > 0:
            total += (r["step"] - prev) / r["steps_per_s"]
        prev = r["step"]
    return total
