"""The SAC recipe both behaviour learners follow, and what both write while they train.

A learner directory holds `evals.csv` (step, return_mean, return_std, episodes, wall_s),
`snapshots/STEP.safetensors` (the actor at each evaluation: what `behavior select` picks
from and `collect` rolls out) and `state.json` (recipe, steps done, wall time), plus the
learner's own checkpoint files (dtbench's: checkpoint.pt and replay.npz; SB3's: sac.zip and
replay.pkl).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtbench.behavior.policy import TanhGaussianActor
from dtbench.envs import EnvInfo, make_env


@dataclass(frozen=True)
class SACRecipe:
    """SB3 / RL-zoo SAC settings for MuJoCo locomotion (rl-baselines3-zoo hyperparams/sac.yml)."""

    total_steps: int = 1_000_000
    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    learning_starts: int = 10_000
    net_arch: tuple[int, ...] = (256, 256)
    seed: int = 0
    eval_every: int = 10_000  # env steps between evaluations (and actor snapshots)
    eval_episodes: int = 10  # stochastic-policy episodes per evaluation
    checkpoint_every: int = 20_000
    threads: int = 1  # leave the other core to the rest of the machine


def evaluate_actor(
    actor: TanhGaussianActor, env: EnvInfo, episodes: int, seed: int, deterministic: bool = False
) -> tuple[float, float]:
    """Mean and std of the return of `episodes` episodes, one per env (reset seeds seed+i),
    with sampled actions (or the mean action when deterministic)."""
    rng = np.random.default_rng(seed)
    policy = actor.numpy_policy(rng, deterministic=deterministic)
    envs = [make_env(env) for _ in range(episodes)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    returns = np.zeros(episodes)
    live = np.arange(episodes)
    while len(live):
        act = policy(obs[live])
        done = np.zeros(len(live), bool)
        for j, i in enumerate(live):
            o, r, term, trunc, _ = envs[i].step(act[j])
            returns[i] += r
            obs[i] = o
            done[j] = term or trunc
        live = live[~done]
    for e in envs:
        e.close()
    return float(returns.mean()), float(returns.std())


def append_eval(work: Path, n: int, mean: float, std: float, episodes: int, wall: float) -> None:
    """One row of a learner's evals.csv (step, return_mean, return_std, episodes, wall_s)."""
    path = work / "evals.csv"
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["step", "return_mean", "return_std", "episodes", "wall_s"])
        w.writerow([n, f"{mean:.3f}", f"{std:.3f}", episodes, f"{wall:.1f}"])


def trim_evals(work: Path, step: int) -> None:
    """Evaluations logged after the checkpoint are redone by the resumed run."""
    path = work / "evals.csv"
    if not path.exists():
        return
    rows = list(csv.reader(path.read_text().splitlines()))
    keep = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= step]
    path.write_text("\n".join(",".join(r) for r in keep) + "\n")
