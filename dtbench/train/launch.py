"""What `dtbench train` runs: its flags, from the command line or a file, resolved into one
TrainConfig, and the run directory's default name.

A launch file is a TOML file whose keys are the training flags (`dataset`, `model`,
`preset`, `context`, `steps`, `seed`, `out`, `timestep_embedding`, `residual`, `layers`,
`heads`, `width`, `dropout`, `top_percent`, `activation`, `init`, `head_layers`, `rtg_clip`,
`match_targets`, `device`, `bf16`, and `set`: a table of config
overrides), or an existing run's run.json, which re-launches its resolved config on its
dataset. Flags given on the command line win over the file.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from dtbench.errors import UserError
from dtbench.models.config import ModelConfig
from dtbench.train.config import PRESETS, TrainConfig, parse_overrides, resolve_config

# flag -> the config key it sets
FLAG_KEYS = {
    "model": "model",
    "context": "context",
    "steps": "steps",
    "seed": "seed",
    "timestep_embedding": "timestep_embedding",
    "residual": "residual",
    "layers": "n_layer",
    "heads": "n_head",
    "width": "d_model",
    "dropout": "dropout",
    "top_percent": "top_percent",
    "activation": "activation",
    "init": "init",
    "head_layers": "head_layers",
    "rtg_clip": "rtg_clip",
    "match_targets": "match_targets",
    "device": "device",
    "bf16": "bf16",
}
FILE_KEYS = {*FLAG_KEYS, "dataset", "preset", "out", "set"}
# left out of run names: they change how a run runs, not what it learns
_UNNAMED = {"seed", "device", "bf16", "threads", "checkpoint_every", "log_every", "model"}
_MODEL_KEYS = {f.name for f in fields(ModelConfig)}


def read_launch_file(path: Path) -> tuple[dict[str, Any], TrainConfig | None]:
    """(flags, base config): a TOML launch file gives flags; a run.json gives its dataset
    and its resolved config as the base."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"--config {path} does not exist")
    if path.suffix == ".json":
        from dtbench.train.rundir import read_run

        meta = read_run(path.parent) if path.name == "run.json" else None
        if meta is None:
            raise UserError(f"--config {path}: a JSON config is a run directory's run.json")
        return {"dataset": meta["dataset"]["path"]}, TrainConfig.from_dict(meta["config"])
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is not valid TOML: {e}") from None
    extra = sorted(set(doc) - FILE_KEYS)
    if extra:
        raise UserError(
            f"{path}: unknown key(s) {', '.join(extra)} (known: {', '.join(sorted(FILE_KEYS))})"
        )
    if "set" in doc and not isinstance(doc["set"], dict):
        raise UserError(f"{path}: set must be a table of config overrides")
    return doc, None


def resolve_launch(
    flags: dict[str, Any], overrides: list[str], obs_dim: int, act_dim: int, base=None
) -> TrainConfig:
    """The config a launch trains: the base config (a run.json's) or the preset, then the
    flags, then `--set key=value` overrides; every value checked."""
    kv = {FLAG_KEYS[k]: v for k, v in flags.items() if k in FLAG_KEYS and v is not None}
    file_set = flags.get("set") or {}
    kv.update(parse_overrides([f"{k}={json.dumps(v)}" for k, v in file_set.items()]))
    kv.update(parse_overrides(overrides))
    if base is None:
        return resolve_config(
            flags.get("preset") or "cpu", kv.pop("model", "dt"), obs_dim, act_dim, kv
        )
    if (base.model.obs_dim, base.model.act_dim) != (obs_dim, act_dim):
        raise UserError("the run.json's model dims do not fit the dataset's env")
    model_kv = {k: v for k, v in kv.items() if k in _MODEL_KEYS}
    train_kv = {k: v for k, v in kv.items() if k not in _MODEL_KEYS}
    try:
        return replace(base, model=replace(base.model, **model_kv), **train_kv)
    except (TypeError, ValueError) as e:
        raise UserError(f"bad training config: {e}") from None


def run_name(cfg: TrainConfig, env_name: str, level: str, preset: str | None) -> str:
    """ENV-LEVEL__MODEL_K{K}[_key-value...]__seedS: every setting that differs from the
    preset's default for the model is in the name, so variants never share a directory."""
    ref = resolve_config(
        preset if preset in PRESETS else "cpu",
        cfg.model.model,
        cfg.model.obs_dim,
        cfg.model.act_dim,
        {},
    )
    parts = []
    for section, base in ((cfg.model, ref.model), (cfg, ref)):
        for f in fields(section):
            if f.name in _UNNAMED | {"context", "obs_dim", "act_dim"}:
                continue
            v, r = getattr(section, f.name), getattr(base, f.name)
            if v != r:
                parts.append(f"_{f.name}-{_short(v)}")
    variant = f"{cfg.model.model}_K{cfg.model.context}{''.join(parts)}"
    return f"{env_name}-{level}__{variant}__seed{cfg.seed}"


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)
