"""Model registry: one config type, one constructor per name.

The model classes are imported when a model is built, so that reading a config (a report,
a study file) does not load torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dtbench.models.config import MODEL_NAMES, ModelConfig

if TYPE_CHECKING:
    from torch import nn


def model_class(name: str, recorded: dict | None = None) -> type[nn.Module]:
    from dtbench.models.registry import load_class

    return load_class(name, recorded)


def build_model(cfg: ModelConfig, recorded: dict | None = None) -> nn.Module:
    """The model of `cfg`; a plugin that fails to build is a one-line error naming it."""
    cls = model_class(cfg.model, recorded)
    try:
        return cls(cfg)
    except Exception as e:
        if cfg.model in MODEL_NAMES:
            raise
        from dtbench.errors import UserError

        raise UserError(f"model '{cfg.model}' failed to build: {type(e).__name__}: {e}") from None


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = ["MODEL_NAMES", "ModelConfig", "build_model", "count_parameters", "model_class"]
