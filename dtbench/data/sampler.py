"""K-step training segments drawn with one vectorized index (no Python loop per sample).

Conventions (docs/models.md, "Data and padding"), identical in training and evaluation:
- states are normalized by the dataset's mean and std (std + 1e-6), computed once;
- returns-to-go are undiscounted sums of future rewards within the episode, precomputed
  once and divided by the env's RTG scale (1000);
- a segment starts at a transition drawn uniformly from the flat arrays, which samples
  trajectories in proportion to their length as DT does, and runs for up to K steps inside
  its episode; it is right-padded with zeros and `mask` is False on the padding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dtbench.data.format import Trajectories
from dtbench.errors import UserError


def returns_to_go(rewards: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """R̂_t = Σ_{t' ≥ t} r_t' within each episode, float64 reverse cumulative sums."""
    r = rewards.astype(np.float64)
    csum = np.cumsum(r[::-1])[::-1]  # suffix sums over the whole array
    ends = starts + lengths  # exclusive
    after = np.append(csum, 0.0)[ends]  # what lies beyond each episode's end
    return csum - np.repeat(after, lengths)


def state_stats(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and std (+1e-6) of the dataset's states, as DT computes them."""
    obs = observations.astype(np.float64)
    return obs.mean(0).astype(np.float32), (obs.std(0) + 1e-6).astype(np.float32)


def top_episodes(returns: np.ndarray, percent: float) -> np.ndarray:
    """Indices of the best `percent`% of episodes by return (at least one), for %BC."""
    if not 0 < percent <= 100:
        raise UserError(f"--top-percent must be in (0, 100], got {percent}")
    n = max(1, int(round(len(returns) * percent / 100.0)))
    return np.sort(np.argsort(-returns, kind="stable")[:n])


@dataclass
class Batch:
    states: torch.Tensor  # (B, K, obs_dim) float32, normalized
    actions: torch.Tensor  # (B, K, act_dim) float32
    rtg: torch.Tensor  # (B, K, 1) float32, scaled
    timesteps: torch.Tensor  # (B, K) int64
    mask: torch.Tensor  # (B, K) bool, True on real steps

    def to(self, device: torch.device | str) -> Batch:
        return Batch(
            *(
                getattr(self, k).to(device, non_blocking=True)
                for k in ("states", "actions", "rtg", "timesteps", "mask")
            )
        )


class SegmentSampler:
    """Draws batches of K-step segments from a dataset."""

    def __init__(
        self,
        t: Trajectories,
        context: int,
        rtg_scale: float,
        state_mean: np.ndarray,
        state_std: np.ndarray,
        episodes: np.ndarray | None = None,
        seed: int = 0,
    ) -> None:
        self.context = context
        starts, lengths = t.episode_starts, t.episode_lengths
        self.states = ((t.observations - state_mean) / state_std).astype(np.float32)
        self.actions = t.actions
        self.rtg = (returns_to_go(t.rewards, starts, lengths) / rtg_scale).astype(np.float32)
        episode_of = np.repeat(np.arange(len(starts)), lengths)
        self.timesteps = np.arange(len(t.rewards)) - starts[episode_of]
        self.episode_end = (starts + lengths)[episode_of]  # exclusive end of each row's episode
        self.start_rows = (
            np.arange(len(t.rewards))
            if episodes is None
            else np.flatnonzero(np.isin(episode_of, episodes))
        )
        self.rng = np.random.default_rng(seed)

    def sample(self, batch_size: int) -> Batch:
        start = self.start_rows[self.rng.integers(len(self.start_rows), size=batch_size)]
        rows = start[:, None] + np.arange(self.context)
        end = self.episode_end[start][:, None]
        mask = rows < end
        rows = np.minimum(rows, end - 1)  # clamp, then zero the padding
        m = mask[..., None]
        return Batch(
            torch.from_numpy(self.states[rows] * m),
            torch.from_numpy(self.actions[rows] * m),
            torch.from_numpy(self.rtg[rows][..., None] * m),
            torch.from_numpy(self.timesteps[rows] * mask),
            torch.from_numpy(mask),
        )

    # The generator's state is saved in checkpoints so a resumed run draws the same batches.
    def get_state(self) -> dict:
        return self.rng.bit_generator.state

    def set_state(self, state: dict) -> None:
        self.rng.bit_generator.state = state
