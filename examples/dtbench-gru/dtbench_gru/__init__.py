"""A Decision GRU for dtbench: the DT's return-conditioned sequence policy with a GRU in place
of the transformer.

At step t the GRU reads one token made of the return-to-go R̂_t, the state s_t and the
previous action a_{t-1} (zeros at the first step), and its hidden state predicts a_t. A GRU
is causal by construction, so right-padded segments never leak padding into real steps.

dtbench gives the model its ModelConfig: obs_dim, act_dim, context, d_model, dropout, and
`options` (this model reads `layers`, default 1).
"""

from __future__ import annotations

import torch
from torch import nn


class DecisionGRU(nn.Module):
    uses_rtg = True  # the target return conditions it: sweeps move it

    def __init__(self, cfg) -> None:
        super().__init__()
        d = cfg.d_model
        layers = int(cfg.options.get("layers", 1))
        self.embed = nn.Linear(1 + cfg.obs_dim + cfg.act_dim, d)
        self.gru = nn.GRU(d, d, num_layers=layers, batch_first=True)
        self.drop = nn.Dropout(cfg.dropout)
        self.head = nn.Sequential(nn.Linear(d, cfg.act_dim), nn.Tanh())

    def _tokens(self, states, actions, rtg):
        prev = torch.cat([torch.zeros_like(actions[:, :1]), actions[:, :-1]], dim=1)
        return self.drop(torch.relu(self.embed(torch.cat([rtg, states, prev], dim=-1))))

    def forward(self, states, actions, rtg, timesteps):
        """a_t for every step of (B, K) segments: (B, K, act_dim)."""
        h, _ = self.gru(self._tokens(states, actions, rtg))
        return self.head(h)

    def predict_last(self, states, actions, rtg, timesteps):
        """a_t for the last step of (B, n) histories: (B, act_dim)."""
        return self.forward(states, actions, rtg, timesteps)[:, -1]
