"""One config type for every model in the registry; saved with each run."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

MODEL_NAMES = ("dt", "ddt", "bc", "rvs", "edt")  # built-ins; plugins: models/registry.py
NO_HISTORY = ("rvs",)  # built-ins that read the current step only (runs made before
# run.json and sweeps recorded a model's own `reads_history`)


def model_label(model: str, context: int, reads_history: bool | None = None) -> str:
    """How tables and titles name a model: "dt K=20"; a model that reads no history (RvS, or
    any model whose class says `reads_history = False`) goes without K, which it would only
    be fed and ignore. `reads_history` is what its run recorded; None: not recorded."""
    if reads_history is None:
        reads_history = model not in NO_HISTORY
    return f"{model} K={context}" if reads_history else model


def reads_history(model) -> bool:
    """A model's (or model class's) `reads_history`, True unless it says otherwise."""
    return getattr(model, "reads_history", True) is not False


def known_model(name: str) -> bool:
    from dtbench.models.registry import known

    return isinstance(name, str) and known(name)


_TYPES = {"int": (int,), "float": (int, float), "str": (str,), "bool": (bool,)}


def check_types(cfg) -> None:
    """Each field of a config dataclass holds its annotated type (a value from a file or
    `--set` that does not fit is named, not left to fail later in arithmetic)."""
    for f in fields(cfg):
        want = _TYPES.get(str(f.type))
        v = getattr(cfg, f.name)
        if want is None:
            continue
        ok = isinstance(v, want) and (bool in want or not isinstance(v, bool))
        if not ok:
            raise ValueError(f"{f.name} must be {f.type}, got {v!r}")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of a DT-style policy. Defaults are the DT paper's gym settings."""

    model: str = "dt"  # dt | ddt | bc
    obs_dim: int = 11
    act_dim: int = 3
    context: int = 20  # K timesteps of history; K=1 means no history
    n_layer: int = 3
    n_head: int = 1
    d_model: int = 128
    dropout: float = 0.1  # embedding, attention and residual dropout, as DT uses one value
    timestep_embedding: str = "lookup"  # lookup | sinusoidal (learnable, sinusoidal init)
    residual: str = "plain"  # plain | gated (GTrXL gate in place of each residual add)
    gate_bias: float = 2.0  # b_g of the GTrXL gate; > 0 starts each layer near identity
    max_timestep: int = 1000  # timestep embedding rows; later timesteps use the last row
    head_layers: int = 2  # ddt/bc action head: Linear layers in the MLP (1 = linear)
    adaln_init: str = "identity"  # ddt: identity (gamma=1, beta=0 at init) | random
    fast_dropout: bool = True  # 16-bit-threshold dropout masks (see blocks.fast_dropout)
    activation: str = "gelu"  # MLP and head nonlinearity: gelu | relu (the DT gym code's)
    # gpt2: N(0, 0.02) everywhere (GPT-2's init); reference: GPT-2's init inside the
    # transformer only, PyTorch's defaults for the embeddings and the action head, as the DT
    # paper's gym code (its GPT2Model initialises itself; its nn.Linear/nn.Embedding not)
    init: str = "gpt2"
    rtg_clip: str = "none"  # ddt: none | data (clip the conditioning return to the data's)
    mlp_width: int = 1024  # rvs: hidden width (RvS-R for D4RL gym: 2 × 1024)
    mlp_layers: int = 2  # rvs: hidden layers
    rtg_conditioning: str = "average"  # rvs: average (RvS's default) | total (DT's)
    options: dict = field(default_factory=dict)  # a plugin model's own settings

    def __post_init__(self) -> None:
        check_types(self)
        checks = [
            (
                known_model(self.model),
                f"unknown model '{self.model}': one of {', '.join(MODEL_NAMES)}, an installed "
                "dtbench.models entry point, or package.module:Name",
            ),
            (isinstance(self.options, dict), "options must be a table of the model's settings"),
            (self.mlp_width >= 1 and self.mlp_layers >= 1, "mlp_width and mlp_layers must be >= 1"),
            (
                self.rtg_conditioning in ("average", "total"),
                "rtg_conditioning must be average or total",
            ),
            (self.context >= 1, "context must be >= 1"),
            (self.n_layer >= 1 and self.n_head >= 1, "layers and heads must be >= 1"),
            (self.d_model % self.n_head == 0, "width must be a multiple of heads"),
            (0.0 <= self.dropout < 1.0, "dropout must be in [0, 1)"),
            (
                self.timestep_embedding in ("lookup", "sinusoidal"),
                "timestep_embedding must be lookup or sinusoidal",
            ),
            (self.residual in ("plain", "gated"), "residual must be plain or gated"),
            (self.head_layers >= 1, "head_layers must be >= 1"),
            (self.adaln_init in ("identity", "random"), "adaln_init must be identity or random"),
            (self.activation in ("gelu", "relu"), "activation must be gelu or relu"),
            (self.init in ("gpt2", "reference"), "init must be gpt2 or reference"),
            (self.rtg_clip in ("none", "data"), "rtg_clip must be none or data"),
            (self.rtg_clip == "none" or self.model == "ddt", "rtg_clip data is for ddt only"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    @property
    def tokens_per_step(self) -> int:
        return 3 if self.model in ("dt", "edt") else 2

    @property
    def seq_len(self) -> int:
        return self.tokens_per_step * self.context

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
