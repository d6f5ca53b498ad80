"""Model registry: one config type, one constructor per name.

The model classes are imported when a model is built, so that reading a config (a report,
a study file) does not load torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dtbench.models.config import MODEL_NAMES, ModelConfig

if TYPE_CHECKING:
    from torch import nn


def model_class(name: str) -> type[nn.Module]:
    from dtbench.models.ddt import StateActionTransformer
    from dtbench.models.dt import DecisionTransformer

    return {"dt": DecisionTransformer, "ddt": StateActionTransformer, "bc": StateActionTransformer}[
        name
    ]


def build_model(cfg: ModelConfig) -> nn.Module:
    return model_class(cfg.model)(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = ["MODEL_NAMES", "ModelConfig", "build_model", "count_parameters", "model_class"]
