"""RvS-R (Emmons et al. 2021, "RvS: What is Essential for Offline RL via Supervised
Learning?"): an MLP on (state, return conditioning) with no history.

Follows scottemmons/rvs (`policies.py`, `layers.py`): hidden layers of ReLU (2 × 1024 for
D4RL gym), a diagonal Gaussian output with a linear mean and a state-independent learned
log-std (initialised at 0), orthogonal init (gain √2 for hidden layers, 0.01 for the
output), trained by the Gaussian negative log-likelihood of the data's actions. Conditioning
on the *average* reward-to-go (the paper's default for D4RL gym: the return still to come
divided by the steps still to come, `rtg_conditioning = "average"`) or the total
(`"total"`, as DT). docs/models.md lists what differs from the reference.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dtbench.models.config import ModelConfig


class RvS(nn.Module):
    uses_rtg = True
    reads_history = False  # the current state and target only (dtbench check-model checks it)

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        dims = [cfg.obs_dim + 1, *[cfg.mlp_width] * cfg.mlp_layers]
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            lin = nn.Linear(a, b)
            nn.init.orthogonal_(lin.weight, gain=math.sqrt(2))
            nn.init.zeros_(lin.bias)
            layers += [lin, nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        self.mean = nn.Linear(dims[-1], cfg.act_dim)
        nn.init.orthogonal_(self.mean.weight, gain=0.01)
        nn.init.zeros_(self.mean.bias)
        self.log_std = nn.Parameter(torch.zeros(cfg.act_dim))

    def _condition(self, rtg: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """The conditioning value: R̂_t/scale, or (average) R̂_t/scale · H/(H − t), the return
        still to come per step still to come, in the same units (H = max_timestep)."""
        if self.cfg.rtg_conditioning == "total":
            return rtg
        h = float(self.cfg.max_timestep)
        left = (h - timesteps.to(rtg.dtype)).clamp(min=1.0)[..., None]
        return rtg * (h / left)

    def _mean(self, states, rtg, timesteps) -> torch.Tensor:
        x = torch.cat([states, self._condition(rtg, timesteps)], dim=-1)
        return self.mean(self.trunk(x))

    def forward(self, states, actions, rtg, timesteps) -> torch.Tensor:
        """The Gaussian's mean at every step, clipped to the action box: (B, K, act_dim)."""
        return self._mean(states, rtg, timesteps).clamp(-1.0, 1.0)

    def predict_last(self, states, actions, rtg, timesteps) -> torch.Tensor:
        return self._mean(states[:, -1:], rtg[:, -1:], timesteps[:, -1:])[:, 0].clamp(-1.0, 1.0)

    def loss(self, batch) -> torch.Tensor:
        """Gaussian negative log-likelihood of the data's actions, over real steps."""
        mean = self._mean(batch.states, batch.rtg, batch.timesteps).float()
        log_std = self.log_std.float()
        z = (batch.actions - mean) / log_std.exp()
        nll = (0.5 * z * z + log_std + 0.5 * math.log(2 * math.pi)).sum(-1)
        mask = batch.mask.float()
        return (nll * mask).sum() / mask.sum()
