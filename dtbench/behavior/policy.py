"""The behaviour policies' actor: SB3 SAC's tanh-Gaussian MLP, without SB3.

Collecting a dataset only needs the actor. Its weights are saved as safetensors (the shipped
policies in datasets/policies/ are such files) and rolled out with numpy noise, so a seed
reproduces the data exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from dtbench.errors import UserError

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SB3's clamp on the actor's log std


class TanhGaussianActor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        layers: list[nn.Module] = []
        d = obs_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.latent_pi = nn.Sequential(*layers)
        self.mu = nn.Linear(d, act_dim)
        self.log_std = nn.Linear(d, act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.latent_pi(obs)
        return self.mu(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def numpy_policy(
        self,
        rng: np.random.Generator,
        deterministic: bool = False,
        sample_prob: float | None = None,
    ):
        """obs (E, obs_dim) -> actions: tanh(mu + std · ε) with ε ~ N(0, 1) drawn from `rng`
        (D4RL rolled out sampled actions), or tanh(mu) when deterministic. With
        `sample_prob` p, each row takes the sampled action with probability p and the mean
        action otherwise (NeoRL's conservative data: p = 0.2).

        The MLP runs in numpy on a copy of the weights: for a handful of observations a
        torch call costs more in dispatch (and thread wake-ups) than the arithmetic.
        """
        hidden = [
            (m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
            for m in self.latent_pi
            if isinstance(m, nn.Linear)
        ]
        w_mu, b_mu = self.mu.weight.detach().numpy().T.copy(), self.mu.bias.detach().numpy()
        w_ls, b_ls = (
            self.log_std.weight.detach().numpy().T.copy(),
            self.log_std.bias.detach().numpy(),
        )

        def act(obs: np.ndarray) -> np.ndarray:
            h = np.asarray(obs, np.float32)
            for w, b in hidden:
                h = np.maximum(h @ w + b, 0.0)
            mu = h @ w_mu + b_mu
            if deterministic:
                return np.tanh(mu)
            std = np.exp(np.clip(h @ w_ls + b_ls, LOG_STD_MIN, LOG_STD_MAX))
            noise = std * rng.standard_normal(mu.shape).astype(np.float32)
            if sample_prob is not None:
                noise *= (rng.random(len(mu)) < sample_prob)[:, None]
            return np.tanh(mu + noise)

        return act


def actor_from_sb3(model) -> TanhGaussianActor:
    """Copy an SB3 SAC model's actor weights into a TanhGaussianActor."""
    src = model.policy.actor
    obs_dim = src.latent_pi[0].in_features
    hidden = tuple(m.out_features for m in src.latent_pi if isinstance(m, nn.Linear))
    actor = TanhGaussianActor(obs_dim, src.mu.out_features, hidden)
    actor.load_state_dict({k: v.detach().cpu().clone() for k, v in src.state_dict().items()})
    return actor.eval()


def save_actor(actor: TanhGaussianActor, path: Path) -> None:
    from safetensors.torch import save_file

    from dtbench.fsutil import write_with

    state = {k: v.contiguous() for k, v in actor.state_dict().items()}
    write_with(path, lambda p: save_file(state, p))


def load_actor(path: Path) -> TanhGaussianActor:
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise UserError(f"behaviour policy {path} does not exist")
    state = load_file(path)
    linear = sorted(k for k in state if k.startswith("latent_pi.") and k.endswith(".weight"))
    hidden = tuple(state[k].shape[0] for k in linear)
    actor = TanhGaussianActor(state[linear[0]].shape[1], state["mu.weight"].shape[0], hidden)
    actor.load_state_dict(state)
    return actor.eval()
