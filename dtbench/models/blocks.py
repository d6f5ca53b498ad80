"""Transformer pieces shared by DT, DDT and BC: causal attention, MLP, gated residuals,
timestep embeddings, and a cheaper dropout."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dtbench.models.config import ModelConfig


def fast_dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Inverted dropout whose mask costs one random int64 per 4 elements.

    `torch.bernoulli_` draws one random number per element and was a quarter of a training
    step on a 2-core CPU (docs/benchmarks.md). Here each random 64-bit word gives four 16-bit
    uniforms; an element is kept when its uniform is >= round(p * 65536). The drop rate is p
    within 1/65536. On CUDA, F.dropout is already fast and is used instead.
    """
    if not training or p == 0.0:
        return x
    if x.is_cuda:
        return F.dropout(x, p, True)
    n = x.numel()
    words = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64)
    u16 = words.view(torch.int16)[:n].view(x.shape)
    # int16 covers [-32768, 32767]; keep where (u16 + 32768) >= threshold
    keep = u16 >= int(round(p * 65536)) - 32768
    # one autograd multiply by a pre-scaled mask (the mask itself needs no gradient)
    return x * keep.to(x.dtype).mul_(1.0 / (1.0 - p))


class Dropout(nn.Module):
    def __init__(self, p: float, fast: bool) -> None:
        super().__init__()
        self.p, self.fast = p, fast

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fast:
            return fast_dropout(x, self.p, self.training)
        return F.dropout(x, self.p, self.training)


class CausalSelfAttention(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.n_head = cfg.n_head
        self.qkv = nn.Linear(cfg.d_model, 3 * cfg.d_model)
        self.proj = nn.Linear(cfg.d_model, cfg.d_model)
        self.attn_p = cfg.dropout
        self.resid_drop = Dropout(cfg.dropout, cfg.fast_dropout)

    def forward(
        self, x: torch.Tensor, last_only: bool = False, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Causal self-attention; `last_only` returns the last position alone, (B, 1, d) (an
        int m: the last m positions). `mask` (T, T) bool, True where a query may attend,
        replaces the causal mask (a model that hides some keys, as EDT hides later return
        tokens; it must stay causal)."""
        b, t, d = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.n_head, d // self.n_head).permute(2, 0, 3, 1, 4)
        m = int(last_only)
        if m:  # the last queries only
            q = q[:, :, -m:]
            if mask is None and m > 1:
                mask = torch.ones(t, t, dtype=torch.bool, device=x.device).tril()
            mask = None if mask is None else mask[-m:]
        # No padding mask is needed: sequences are right-padded, so under the causal mask no
        # valid position ever attends to a padded one (docs/models.md, "Padding").
        y = F.scaled_dot_product_attention(
            q,
            k,
            v,
            attn_mask=mask,
            is_causal=mask is None and not last_only,
            dropout_p=self.attn_p if self.training else 0.0,
        )
        t = q.shape[2]
        return self.resid_drop(self.proj(y.transpose(1, 2).reshape(b, t, d)))


ACTIVATIONS = {"gelu": nn.GELU, "relu": nn.ReLU}


class MLP(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.fc = nn.Linear(cfg.d_model, 4 * cfg.d_model)
        self.act = ACTIVATIONS[cfg.activation]()
        self.proj = nn.Linear(4 * cfg.d_model, cfg.d_model)
        self.drop = Dropout(cfg.dropout, cfg.fast_dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.drop(self.proj(self.act(self.fc(x))))


class GRUGate(nn.Module):
    """GTrXL's gate in place of a residual add (Parisotto et al. 2019):
    r = σ(W_r y + U_r x), z = σ(W_z y + U_z x − b_g), ĥ = tanh(W_g y + U_g (r ⊙ x)),
    out = (1 − z) ⊙ x + z ⊙ ĥ, with x the skip stream and y the sublayer output."""

    def __init__(self, d: int, gate_bias: float) -> None:
        super().__init__()
        self.w = nn.Linear(d, 3 * d, bias=False)  # W_r, W_z, W_g stacked
        self.u_rz = nn.Linear(d, 2 * d, bias=False)  # U_r, U_z stacked
        self.u_g = nn.Linear(d, d, bias=False)
        self.gate_bias = gate_bias

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        wr, wz, wg = self.w(y).chunk(3, dim=-1)
        ur, uz = self.u_rz(x).chunk(2, dim=-1)
        r = torch.sigmoid(wr + ur)
        z = torch.sigmoid(wz + uz - self.gate_bias)
        h = torch.tanh(wg + self.u_g(r * x))
        return (1 - z) * x + z * h


class Block(nn.Module):
    """Pre-LayerNorm GPT-2 block; the residual adds become GTrXL gates when residual=gated."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(cfg.d_model)
        self.attn = CausalSelfAttention(cfg)
        self.ln2 = nn.LayerNorm(cfg.d_model)
        self.mlp = MLP(cfg)
        self.gated = cfg.residual == "gated"
        if self.gated:
            self.gate1 = GRUGate(cfg.d_model, cfg.gate_bias)
            self.gate2 = GRUGate(cfg.d_model, cfg.gate_bias)

    def forward(
        self, x: torch.Tensor, last_only: bool = False, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        a = self.attn(self.ln1(x), last_only, mask)
        if last_only:
            x = x[:, -int(last_only) :]
        if self.gated:
            x = self.gate1(x, a)
            return self.gate2(x, self.mlp(self.ln2(x)))
        x = x + a
        return x + self.mlp(self.ln2(x))


def interleave(*per_step: torch.Tensor) -> torch.Tensor:
    """Token streams of shape (B, K, d) → one sequence (B, n·K, d) in step order: the
    first stream's token of step 1, the second's, …, then step 2."""
    b, k, d = per_step[0].shape
    return torch.stack(per_step, dim=2).reshape(b, len(per_step) * k, d)


def sinusoidal_table(n: int, d: int) -> torch.Tensor:
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    table = torch.zeros(n, d)
    table[:, 0::2] = torch.sin(pos * freq)
    table[:, 1::2] = torch.cos(pos * freq[: d // 2])
    return table


class TimestepEmbedding(nn.Module):
    """DT's learned lookup table, or the same table initialised with sinusoids (trainable)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.table = nn.Embedding(cfg.max_timestep, cfg.d_model)
        self.max_index = cfg.max_timestep - 1
        self.kind = cfg.timestep_embedding

    @torch.no_grad()
    def init_table(self) -> None:
        """Call after the model-wide init: sinusoidal tables start from sinusoids."""
        if self.kind == "sinusoidal":
            self.table.weight.copy_(sinusoidal_table(*self.table.weight.shape))

    def forward(self, timesteps: torch.Tensor) -> torch.Tensor:
        # Evaluation can run past the longest training episode: reuse the last row.
        return self.table(timesteps.clamp(0, self.max_index))


class Backbone(nn.Module):
    """Embedding LayerNorm and dropout, the blocks, and the final LayerNorm."""

    def __init__(self, cfg: ModelConfig, final_ln: bool = True) -> None:
        super().__init__()
        self.embed_ln = nn.LayerNorm(cfg.d_model)
        self.drop = Dropout(cfg.dropout, cfg.fast_dropout)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(cfg.d_model) if final_ln else nn.Identity()

    def forward(
        self, tokens: torch.Tensor, last_only: bool = False, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Hidden states of every token, or (`last_only`) of the last token, (B, 1, d): the
        final block then computes that one query, which is all evaluation needs. `mask`:
        see CausalSelfAttention."""
        x = self.drop(self.embed_ln(tokens))
        for i, block in enumerate(self.blocks):
            x = block(x, last_only if i == len(self.blocks) - 1 else False, mask)
        return self.ln_f(x)


def init_weights(module: nn.Module) -> None:
    """GPT-2 initialisation, as DT (through HuggingFace's GPT2Model) uses."""
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Embedding):
        nn.init.normal_(module.weight, std=0.02)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


def scale_residual_projections(model: nn.Module, n_layer: int) -> None:
    """GPT-2's init for the projections that feed the residual stream: std 0.02/sqrt(2L)."""
    std = 0.02 / math.sqrt(2 * n_layer)
    for name, p in model.named_parameters():
        if name.endswith(("attn.proj.weight", "mlp.proj.weight")):
            nn.init.normal_(p, std=std)


def initialize(model: nn.Module, cfg: ModelConfig) -> None:
    """`gpt2`: GPT-2's init for every module. `reference`: GPT-2's init for the transformer
    (`model.backbone`) only; the embeddings and the head keep PyTorch's defaults, as in the
    DT paper's gym code. Residual projections get GPT-2's 0.02/sqrt(2L) either way."""
    (model if cfg.init == "gpt2" else model.backbone).apply(init_weights)
    scale_residual_projections(model.backbone, cfg.n_layer)


def mlp_head(d: int, out: int, layers: int, activation: str = "gelu") -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers - 1):
        mods += [nn.Linear(d, d), ACTIVATIONS[activation]()]
    mods += [nn.Linear(d, out), nn.Tanh()]
    return nn.Sequential(*mods)
