"""The Decoupled Decision Transformer (DDT; Wang et al. 2026, arXiv 2601.15953) and the BC baseline.

Both see only (s_t, a_t) tokens: 2K tokens for K steps. DDT conditions on the current
return-to-go R̂_t alone, through adaptive LayerNorm on the final hidden state of the s_t
token (`γ, β = Linear(1 → 2d)(R̂_t)`, `h' = γ ⊙ norm(h) + β`), then an MLP action head.
BC is the same network with a plain (learned-affine) LayerNorm there: no return at all.
docs/models.md says why each open choice was made.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dtbench.models.blocks import Backbone, TimestepEmbedding, initialize, interleave, mlp_head
from dtbench.models.config import ModelConfig


class AdaLN(nn.Module):
    """LayerNorm without its own affine, modulated by (γ, β) from a linear map of R̂_t."""

    def __init__(self, d: int, init: str) -> None:
        super().__init__()
        self.d = d
        self.to_scale_shift = nn.Linear(1, 2 * d)
        self.init = init

    @torch.no_grad()
    def reset(self) -> None:
        if self.init == "identity":
            # adaLN-Zero style: γ = 1, β = 0 whatever R̂_t is, so training starts from a
            # plain LayerNorm and learns how much the return should move the features.
            nn.init.zeros_(self.to_scale_shift.weight)
            self.to_scale_shift.bias.copy_(torch.cat([torch.ones(self.d), torch.zeros(self.d)]))

    def forward(self, h: torch.Tensor, rtg: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.to_scale_shift(rtg).chunk(2, dim=-1)
        return gamma * F.layer_norm(h, (self.d,)) + beta


class StateActionTransformer(nn.Module):
    """(s, a) tokens; `ddt` adds adaLN on R̂_t before the head, `bc` uses no return."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.uses_rtg = cfg.model == "ddt"
        self.embed_state = nn.Linear(cfg.obs_dim, d)
        self.embed_action = nn.Linear(cfg.act_dim, d)
        self.timestep = TimestepEmbedding(cfg)
        # the backbone's final LayerNorm is replaced by the conditioning norm below
        self.backbone = Backbone(cfg, final_ln=False)
        self.norm = AdaLN(d, cfg.adaln_init) if self.uses_rtg else nn.LayerNorm(d)
        self.predict_action = mlp_head(d, cfg.act_dim, cfg.head_layers, cfg.activation)
        initialize(self, cfg)
        self.timestep.init_table()
        if self.uses_rtg:
            self.norm.reset()
        # rtg_clip = data: the conditioning return is clipped to the training data's range
        # (scaled), set by the trainer and saved with the weights
        if cfg.rtg_clip == "data":
            self.register_buffer("rtg_bounds", torch.tensor([-torch.inf, torch.inf]))

    def _tokens(self, states, actions, timesteps) -> torch.Tensor:
        time = self.timestep(timesteps)  # s_1, a_1, s_2, ...
        return interleave(self.embed_state(states) + time, self.embed_action(actions) + time)

    def _head(self, h: torch.Tensor, rtg: torch.Tensor) -> torch.Tensor:
        if self.uses_rtg and self.cfg.rtg_clip == "data":
            rtg = rtg.clamp(self.rtg_bounds[0], self.rtg_bounds[1])
        h = self.norm(h, rtg) if self.uses_rtg else self.norm(h)
        return self.predict_action(h)

    def forward(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        rtg: torch.Tensor,
        timesteps: torch.Tensor,
    ) -> torch.Tensor:
        """Predicted a_t for every step; step t sees s_<=t, a_<t and (DDT) R̂_t only."""
        b, k, _ = states.shape
        h = self.backbone(self._tokens(states, actions, timesteps)).reshape(b, k, 2, -1)
        return self._head(h[:, :, 0], rtg)

    def predict_last(self, states, actions, rtg, timesteps) -> torch.Tensor:
        """a_t for the last step only, (B, act_dim): equal to forward(...)[:, -1]."""
        tokens = self._tokens(states, actions, timesteps)[:, :-1]
        h = self.backbone(tokens, last_only=True)[:, 0]
        return self._head(h, rtg[:, -1])
