"""The D4RL-style dataset levels (DESIGN.md "Dataset levels"): how each one is made."""

from __future__ import annotations

import numpy as np

from dtbench.behavior.rollouts import collect
from dtbench.data.format import Trajectories
from dtbench.envs import EnvInfo, check_level
from dtbench.errors import UserError
from dtbench.provenance import command_line, package_versions, utc_now

DEFAULT_TRANSITIONS = {"medium-expert": 2_000_000}
DEFAULT_NUM_ENVS = 8


def default_transitions(level: str) -> int:
    return DEFAULT_TRANSITIONS.get(level, 1_000_000)


def uniform_random_policy(act_dim: int, seed: int):
    """Uniform actions in [-1, 1]^act_dim (the action box of all three envs)."""
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(-1.0, 1.0, size=(len(obs), act_dim)).astype(np.float32)


def build_dataset(
    env: EnvInfo,
    level: str,
    transitions: int,
    seed: int = 0,
    num_envs: int = DEFAULT_NUM_ENVS,
    progress=None,
) -> Trajectories:
    """Roll out the level's behaviour policy and return the dataset with its provenance."""
    check_level(level)
    if transitions <= 0:
        raise UserError(f"--transitions must be positive, got {transitions}")
    if level != "random":
        raise UserError(
            f"level '{level}' needs the trained behaviour policies, which this version of "
            "dtbench does not ship yet; only 'random' can be collected"
        )
    policy = uniform_random_policy(env.act_dim, seed)
    arrays = collect(env, policy, transitions, seed, num_envs, progress, f"{env.name} {level}")
    t = Trajectories(**arrays, env_id=env.env_id, level=level)
    returns = t.episode_returns
    t.attrs = {
        "behavior_policy": "uniform-random",
        "behavior_return_mean": float(returns.mean()),
        "measured_random_return": float(returns.mean()),
        "seed": seed,
        "num_envs": num_envs,
        "collected_at": utc_now(),
        "command_line": command_line(),
        "dtbench_version": package_versions()["dtbench"],
        "package_versions": package_versions(),
    }
    return t
