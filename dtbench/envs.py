"""Env registry: Gymnasium ids, D4RL reference returns, episode length, RTG scale, targets.

Importing this module routes MuJoCo's C-level warnings (e.g. HalfCheetah's "settotalmass is
deprecated") to Python logging, so they neither reach the terminal nor create MUJOCO_LOG.TXT
in the current directory.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco

from dtbench.errors import UserError

log = logging.getLogger("dtbench.mujoco")


def _mujoco_warning(message: str) -> None:
    log.debug("mujoco: %s", message)


# MuJoCo's default handler prints to stderr and appends to ./MUJOCO_LOG.TXT.
mujoco.set_mju_user_warning(_mujoco_warning)


@dataclass(frozen=True)
class EnvInfo:
    """What dtbench needs to know about one locomotion env."""

    name: str
    env_id: str
    obs_dim: int
    act_dim: int
    ref_min: float  # D4RL random reference return (d4rl/infos.py, gym v2 envs)
    ref_max: float  # D4RL expert reference return
    dt_targets: tuple[float, ...]  # the DT paper's evaluation targets
    d4rl_medium_return: float = 0.0  # D4RL's medium policy's mean return (its -medium-v2)
    max_episode_steps: int = 1000
    rtg_scale: float = 1000.0  # DT divides returns-to-go by this

    def normalize(self, ret):
        """D4RL normalized score: 100 · (R − REF_MIN) / (REF_MAX − REF_MIN)."""
        return 100.0 * (ret - self.ref_min) / (self.ref_max - self.ref_min)


ENVS: dict[str, EnvInfo] = {
    e.name: e
    for e in (
        EnvInfo("hopper", "Hopper-v5", 11, 3, -20.272305, 3234.3, (3600.0, 1800.0), 1422.0),
        EnvInfo(
            "halfcheetah", "HalfCheetah-v5", 17, 6, -280.178953, 12135.0, (12000.0, 6000.0), 4770.0
        ),
        EnvInfo("walker2d", "Walker2d-v5", 17, 6, 1.629008, 4592.3, (5000.0, 2500.0), 2852.0),
    )
}

LEVELS = (
    "random",
    "medium",
    "medium-replay",
    "medium-expert",
    "expert",
    # NeoRL-style (Qin et al. 2021): a deterministic policy at 25/50/75% of the best return
    # with occasional sampled actions, small budgets counted in trajectories
    "conservative-low",
    "conservative-medium",
    "conservative-high",
)


def get_env(name: str) -> EnvInfo:
    """Resolve `hopper`, `Hopper-v5` (any case) to its EnvInfo."""
    key = name.strip().lower()
    for info in ENVS.values():
        if key in (info.name, info.env_id.lower()):
            return info
    known = ", ".join(f"{e.name} ({e.env_id})" for e in ENVS.values())
    raise UserError(f"unknown env '{name}': known envs are {known}")


def check_level(level: str) -> str:
    if level not in LEVELS:
        raise UserError(f"unknown level '{level}': choose one of {', '.join(LEVELS)}")
    return level


def make_env(info: EnvInfo, **kwargs):
    """One Gymnasium env with its 1000-step time limit."""
    import gymnasium as gym

    return gym.make(info.env_id, max_episode_steps=info.max_episode_steps, **kwargs)


def _make_by_id(env_id: str, max_episode_steps: int):
    # Module-level so that async workers import dtbench.envs, and with it the quiet handler.
    import gymnasium as gym

    return gym.make(env_id, max_episode_steps=max_episode_steps)


def make_vector_env(info: EnvInfo, num_envs: int, mode: str = "sync", autoreset: str = "same"):
    """A Gymnasium vector env. autoreset: "same" (SAME_STEP, final obs in info), "next"
    (Gymnasium's default NEXT_STEP) or "disabled" (the caller resets slots itself)."""
    from functools import partial

    from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

    modes = {
        "same": AutoresetMode.SAME_STEP,
        "next": AutoresetMode.NEXT_STEP,
        "disabled": AutoresetMode.DISABLED,
    }
    fns = [partial(_make_by_id, info.env_id, info.max_episode_steps)] * num_envs
    cls = {"sync": SyncVectorEnv, "async": AsyncVectorEnv}[mode]
    return cls(fns, autoreset_mode=modes[autoreset])
