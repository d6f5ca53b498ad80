"""Training configuration: one frozen dataclass, presets, and `--set key=value` overrides."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from typing import Any

from dtbench.errors import UserError
from dtbench.models.config import ModelConfig


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run besides the dataset; saved in run.json."""

    model: ModelConfig
    steps: int = 100_000  # gradient steps
    batch_size: int = 64
    lr: float = 1e-4  # AdamW learning rate after warmup
    weight_decay: float = 1e-4  # on weight matrices only (not biases, norms, embeddings)
    warmup_steps: int = 10_000  # linear warmup from lr/warmup to lr, then constant
    grad_clip: float = 0.25  # global grad-norm clip
    seed: int = 0  # model init, dropout and batch sampling
    top_percent: float = 100.0  # train on the best X% of episodes by return (%BC)
    checkpoint_every: int = 1000  # steps between resumable checkpoints
    log_every: int = 100  # steps between metrics.csv rows
    eval_every: int = 0  # steps between in-training evaluations (0 = none) -> evals.csv
    eval_episodes: int = 5  # episodes per DT-paper target at each in-training evaluation
    device: str = "auto"  # auto | cpu | cuda
    bf16: str = "auto"  # auto | on | off: bf16 autocast (auto: on where the CPU has AMX, CUDA)
    threads: int = 0  # torch CPU threads; 0 = all cores

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        rest = {k: v for k, v in d.items() if k in names and k != "model"}
        return cls(model=ModelConfig.from_dict(d["model"]), **rest)


# The DT paper's network (REFERENCE §1), shared by the cpu and paper presets.
_PAPER_NET = dict(context=20, n_layer=3, n_head=1, d_model=128, dropout=0.1)

# Presets fix the schedule and the network size; --context/--steps/--set override them.
PRESETS: dict[str, dict[str, Any]] = {
    # seconds on 2 cores: for CI and tests
    "smoke": dict(
        steps=30,
        batch_size=16,
        lr=1e-3,
        warmup_steps=5,
        checkpoint_every=10,
        log_every=5,
        model=dict(context=5, n_layer=1, n_head=1, d_model=32, dropout=0.1),
    ),
    # a useful model in minutes on 2 cores: the paper's network, a shorter, hotter schedule
    "cpu": dict(
        steps=6000,
        batch_size=64,
        lr=3e-4,
        warmup_steps=600,
        checkpoint_every=1000,
        log_every=100,
        model=_PAPER_NET,
    ),
    # the DT paper's gym settings (REFERENCE §1)
    "paper": dict(
        steps=100_000,
        batch_size=64,
        lr=1e-4,
        warmup_steps=10_000,
        checkpoint_every=5000,
        log_every=500,
        model=_PAPER_NET,
    ),
}

_MODEL_KEYS = {f.name for f in fields(ModelConfig)}
_TRAIN_KEYS = {f.name for f in fields(TrainConfig)} - {"model"}


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """`key=value` pairs; values are JSON when they parse (numbers, true/false), else strings."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().removeprefix("model.")
        if not sep or not key:
            raise UserError(f"--set expects key=value, got '{item}'")
        if key not in _MODEL_KEYS | _TRAIN_KEYS:
            known = ", ".join(sorted(_MODEL_KEYS | _TRAIN_KEYS))
            raise UserError(f"--set: unknown key '{key}' (known: {known})")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def resolve_config(
    preset: str,
    model: str,
    obs_dim: int,
    act_dim: int,
    overrides: dict[str, Any],
) -> TrainConfig:
    """Preset, then the model and env dims, then overrides; every value checked."""
    if preset not in PRESETS:
        raise UserError(f"unknown preset '{preset}': choose one of {', '.join(PRESETS)}")
    p = dict(PRESETS[preset])
    model_kw = {**p.pop("model"), "model": model, "obs_dim": obs_dim, "act_dim": act_dim}
    train_kw = dict(p)
    for k, v in overrides.items():
        (model_kw if k in _MODEL_KEYS else train_kw)[k] = v
    try:
        cfg = TrainConfig(model=ModelConfig(**model_kw), **train_kw)
    except (ValueError, TypeError) as e:
        raise UserError(f"bad training config: {e}") from None
    checks = [
        (cfg.steps >= 1, "steps must be >= 1"),
        (cfg.batch_size >= 1, "batch_size must be >= 1"),
        (cfg.lr > 0, "lr must be > 0"),
        (cfg.warmup_steps >= 0, "warmup_steps must be >= 0"),
        (cfg.checkpoint_every >= 1 and cfg.log_every >= 1, "checkpoint/log intervals must be >= 1"),
        (cfg.device in ("auto", "cpu", "cuda"), "device must be auto, cpu or cuda"),
        (cfg.bf16 in ("auto", "on", "off"), "bf16 must be auto, on or off"),
        (0 < cfg.top_percent <= 100, "top_percent must be in (0, 100]"),
        (cfg.eval_every >= 0 and cfg.eval_episodes >= 1, "eval_every >= 0, eval_episodes >= 1"),
    ]
    for ok, message in checks:
        if not ok:
            raise UserError(f"bad training config: {message}")
    return cfg
