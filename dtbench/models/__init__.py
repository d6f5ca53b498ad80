"""Model registry: one config type, one constructor per name."""

from __future__ import annotations

from torch import nn

from dtbench.models.config import MODEL_NAMES, ModelConfig
from dtbench.models.ddt import StateActionTransformer
from dtbench.models.dt import DecisionTransformer

REGISTRY: dict[str, type[nn.Module]] = {
    "dt": DecisionTransformer,
    "ddt": StateActionTransformer,
    "bc": StateActionTransformer,
}


def build_model(cfg: ModelConfig) -> nn.Module:
    return REGISTRY[cfg.model](cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = ["MODEL_NAMES", "ModelConfig", "build_model", "count_parameters"]
