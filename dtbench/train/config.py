"""Training configuration: one frozen dataclass, presets, and `--set key=value` overrides."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from typing import Any

from dtbench.errors import UserError
from dtbench.models.config import ModelConfig, check_types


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
    bf16: str = "auto"  # auto | on | off: bf16 autocast (auto: CUDA, AMX, AVX-512 BF16)
    threads: int = 0  # torch CPU threads; 0 = all cores
    # exposure matching: a run with context K trains on batches of batch_size ×
    # match_targets / K segments (rounded), so that it sees as many action targets per step
    # as a K = match_targets run: a larger batch below it, a smaller one above (0 = off)
    match_targets: int = 0
    # steps whose weights are kept in RUN/checkpoints/ for later sweeps (budget curves)
    keep_checkpoints: tuple[int, ...] = ()

    @property
    def effective_batch(self) -> int:
        if not self.match_targets:
            return self.batch_size
        return max(1, round(self.batch_size * self.match_targets / self.model.context))

    def __post_init__(self) -> None:
        check_types(self)
        keep = self.keep_checkpoints
        if not isinstance(keep, list | tuple) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in keep
        ):
            raise ValueError(f"keep_checkpoints must be a list of steps >= 1, got {keep!r}")
        object.__setattr__(self, "keep_checkpoints", tuple(sorted(set(keep))))
        checks = [
            (self.steps >= 1, "steps must be >= 1"),
            (self.batch_size >= 1, "batch_size must be >= 1"),
            (self.lr > 0, "lr must be > 0"),
            (self.weight_decay >= 0, "weight_decay must be >= 0"),
            (self.warmup_steps >= 0, "warmup_steps must be >= 0"),
            (self.grad_clip > 0, "grad_clip must be > 0"),
            (self.seed >= 0, f"seed must be >= 0, got {self.seed}"),
            (
                self.checkpoint_every >= 1 and self.log_every >= 1,
                "checkpoint/log intervals must be >= 1",
            ),
            (self.device in ("auto", "cpu", "cuda"), "device must be auto, cpu or cuda"),
            (self.bf16 in ("auto", "on", "off"), "bf16 must be auto, on or off"),
            (0 < self.top_percent <= 100, "top_percent must be in (0, 100]"),
            (
                self.eval_every >= 0 and self.eval_episodes >= 1,
                "eval_every >= 0, eval_episodes >= 1",
            ),
            (self.threads >= 0, "threads must be >= 0"),
            (self.match_targets >= 0, "match_targets must be >= 0 (0 = off)"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        rest = {k: v for k, v in d.items() if k in names and k != "model"}
        return cls(model=ModelConfig.from_dict(d["model"]), **rest)


# The DT paper's network (kzl/decision-transformer gym/experiment.py), shared by the cpu and
# paper presets.
_PAPER_NET = dict(context=20, n_layer=3, n_head=1, d_model=128, dropout=0.1)

_SMOKE_NET = dict(context=5, n_layer=1, n_head=1, d_model=32, dropout=0.1)
# the DT paper's gym code also uses ReLU and leaves its embeddings and head at PyTorch's init
_REFERENCE_NET = {**_PAPER_NET, "activation": "relu", "init": "reference"}
_SCHEDULE_KEYS = ("steps", "batch_size", "lr", "warmup_steps", "checkpoint_every", "log_every")

# Presets fix the schedule and the network size; --context/--steps/--set override them.
PRESETS: dict[str, dict[str, Any]] = {
    name: {**dict(zip(_SCHEDULE_KEYS, schedule, strict=True)), "model": net}
    for name, schedule, net in (
        # seconds on 2 cores: for CI and tests
        ("smoke", (30, 16, 1e-3, 5, 10, 5), _SMOKE_NET),
        # a useful model in minutes on 2 cores: the paper's network, a shorter, hotter schedule
        ("cpu", (6000, 64, 3e-4, 600, 1000, 100), _PAPER_NET),
        # the DT paper's gym settings (kzl/decision-transformer gym/experiment.py)
        ("paper", (100_000, 64, 1e-4, 10_000, 5000, 500), _REFERENCE_NET),
    )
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
        return TrainConfig(model=ModelConfig(**model_kw), **train_kw)
    except (ValueError, TypeError) as e:
        raise UserError(f"bad training config: {e}") from None
