"""The Decision Transformer (Chen et al. 2021), gym/MuJoCo variant (kzl/decision-transformer gym/).

Follows kzl/decision-transformer `gym/decision_transformer/models/decision_transformer.py`:
tokens (R̂_t, s_t, a_t) per step, linear modality embeddings plus a timestep embedding added
to every token, LayerNorm on the stacked tokens, a causal GPT-2 stack, and a_t predicted
from the hidden state of the s_t token through Linear + tanh.
"""

from __future__ import annotations

import torch
from torch import nn

from dtbench.models.blocks import Backbone, TimestepEmbedding, initialize, interleave
from dtbench.models.config import ModelConfig


class DecisionTransformer(nn.Module):
    uses_rtg = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.embed_rtg = nn.Linear(1, d)
        self.embed_state = nn.Linear(cfg.obs_dim, d)
        self.embed_action = nn.Linear(cfg.act_dim, d)
        self.timestep = TimestepEmbedding(cfg)
        self.backbone = Backbone(cfg)
        self.predict_action = nn.Sequential(nn.Linear(d, cfg.act_dim), nn.Tanh())
        initialize(self, cfg)
        self.timestep.init_table()

    def _tokens(self, states, actions, rtg, timesteps) -> torch.Tensor:
        time = self.timestep(timesteps)
        return interleave(  # R̂_1, s_1, a_1, R̂_2, ...
            self.embed_rtg(rtg) + time,
            self.embed_state(states) + time,
            self.embed_action(actions) + time,
        )

    def forward(
        self,
        states: torch.Tensor,  # (B, K, obs_dim), normalized
        actions: torch.Tensor,  # (B, K, act_dim)
        rtg: torch.Tensor,  # (B, K, 1), divided by the RTG scale
        timesteps: torch.Tensor,  # (B, K) int64
    ) -> torch.Tensor:
        """Predicted a_t for every step, (B, K, act_dim); step t sees steps <= t only."""
        b, k, _ = states.shape
        h = self.backbone(self._tokens(states, actions, rtg, timesteps)).reshape(b, k, 3, -1)
        return self.predict_action(h[:, :, 1])

    def predict_last(self, states, actions, rtg, timesteps) -> torch.Tensor:
        """a_t for the last step only, (B, act_dim): equal to forward(...)[:, -1]. The last
        action token (a placeholder at evaluation) is dropped, so s_t is the last token."""
        tokens = self._tokens(states, actions, rtg, timesteps)[:, :-1]
        return self.predict_action(self.backbone(tokens, last_only=True)[:, 0])
