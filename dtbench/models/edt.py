"""Elastic Decision Transformer (Wu, Wang, Hamaya, NeurIPS 2023; kristery/Elastic-DT
`decision_transformer/model.py`): a DT whose history length is chosen at each step.

Tokens (s_t, R̂_t, a_t) per step. Return tokens after the first of the window are hidden
from attention (as the reference, after Multi-Game DT), so the hidden state of s_t sees the
states and actions of the history and only its first return. From it an **expectile head**
estimates the best return reachable from here with this history (expectile regression,
τ = 0.99, on the data's return-to-go); the action comes from the hidden state of R̂_t.

At evaluation (`elastic_last`) every candidate history length L (the full history, then
halving: n, ⌈n/2⌉, ⌈n/4⌉, … ≥ 2) is run on the last L steps and the length with the highest
estimate gives the action; the sweep engine records the lengths chosen. docs/models.md
lists what differs from the reference.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dtbench.models.blocks import Backbone, TimestepEmbedding, initialize, interleave
from dtbench.models.config import ModelConfig

TAU = 0.99  # the expectile: close to the maximum of the returns seen from a history
VALUE_WEIGHT = 0.5  # of the expectile loss, beside the action loss (the reference's)


def candidate_lengths(n: int) -> list[int]:
    """n, ⌈n/2⌉, ⌈n/4⌉, … down to 2 (just 1 when the history has one step)."""
    out, length = [], n
    while True:
        out.append(length)
        if length <= 2:
            return sorted(set(out), reverse=True)
        length = (length + 1) // 2


class ElasticDT(nn.Module):
    uses_rtg = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.embed_state = nn.Linear(cfg.obs_dim, d)
        self.embed_rtg = nn.Linear(1, d)
        self.embed_action = nn.Linear(cfg.act_dim, d)
        self.timestep = TimestepEmbedding(cfg)
        self.backbone = Backbone(cfg)
        self.predict_action = nn.Sequential(nn.Linear(d, cfg.act_dim), nn.Tanh())
        self.predict_value = nn.Linear(d, 1)
        initialize(self, cfg)
        self.timestep.init_table()
        t = 3 * cfg.context
        mask = torch.ones(t, t, dtype=torch.bool).tril()
        mask[:, 4::3] = False  # return tokens of steps 1.. are keys to no one
        self.register_buffer("mask", mask, persistent=False)

    def _tokens(self, states, actions, rtg, timesteps) -> torch.Tensor:
        time = self.timestep(timesteps)
        return interleave(  # s_1, R̂_1, a_1, s_2, ...
            self.embed_state(states) + time,
            self.embed_rtg(rtg) + time,
            self.embed_action(actions) + time,
        )

    def _hidden(self, states, actions, rtg, timesteps) -> torch.Tensor:
        b, k, _ = states.shape
        t = 3 * k
        h = self.backbone(self._tokens(states, actions, rtg, timesteps), mask=self.mask[:t, :t])
        return h.reshape(b, k, 3, -1)

    def forward(self, states, actions, rtg, timesteps) -> torch.Tensor:
        """a_t for every step, from the hidden state of R̂_t: (B, K, act_dim)."""
        return self.predict_action(self._hidden(states, actions, rtg, timesteps)[:, :, 1])

    def values(self, states, actions, rtg, timesteps) -> torch.Tensor:
        """The expectile estimate at every step, from the hidden state of s_t: (B, K)."""
        return self.predict_value(self._hidden(states, actions, rtg, timesteps)[:, :, 0])[..., 0]

    def _last(self, states, actions, rtg, timesteps):
        """(action, value) of the last step: the final block computes s_t's and R̂_t's queries."""
        tokens = self._tokens(states, actions, rtg, timesteps)[:, :-1]  # a_t is not known yet
        t = tokens.shape[1]
        h = self.backbone(tokens, last_only=2, mask=self.mask[:t, :t])
        return self.predict_action(h[:, 1]), self.predict_value(h[:, 0])[:, 0]

    def predict_last(self, states, actions, rtg, timesteps) -> torch.Tensor:
        """a_t with the whole history given: equal to forward(...)[:, -1]."""
        return self._last(states, actions, rtg, timesteps)[0]

    @torch.no_grad()
    def elastic_last(self, states, actions, rtg, timesteps):
        """EDT's inference: the action from the history length with the highest estimated
        return, and the lengths chosen, (B, act_dim), (B,)."""
        n = states.shape[1]
        best_a = best_v = best_len = None
        for length in candidate_lengths(n):
            sl = slice(n - length, n)
            a, v = self._last(states[:, sl], actions[:, sl], rtg[:, sl], timesteps[:, sl])
            if best_v is None:
                best_a, best_v = a, v
                best_len = torch.full_like(v, length, dtype=torch.long)
                continue
            better = v > best_v
            best_a = torch.where(better[:, None], a, best_a)
            best_v = torch.where(better, v, best_v)
            best_len = torch.where(better, torch.full_like(best_len, length), best_len)
        return best_a, best_len

    def loss(self, batch) -> torch.Tensor:
        """Action MSE plus the expectile loss of the value head, both over real steps."""
        h = self._hidden(batch.states, batch.actions, batch.rtg, batch.timesteps)
        mask = batch.mask.float()
        pred = self.predict_action(h[:, :, 1]).float()
        act = (F.mse_loss(pred, batch.actions, reduction="none").mean(-1) * mask).sum()
        value = self.predict_value(h[:, :, 0])[..., 0].float()
        diff = batch.rtg[..., 0] - value
        weight = torch.where(diff > 0, TAU, 1 - TAU)
        expectile = (weight * diff * diff * mask).sum()
        return (act + VALUE_WEIGHT * expectile) / mask.sum()
