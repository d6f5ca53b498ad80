"""`dtbench bench collect`: data-collection throughput against raw vector-env stepping."""

from __future__ import annotations

import time

import numpy as np
import torch

from dtbench.behavior.levels import uniform_random_policy
from dtbench.behavior.policy import TanhGaussianActor
from dtbench.behavior.rollouts import collect
from dtbench.envs import get_env, make_vector_env


def raw_steps_per_s(env_name: str, num_envs: int, steps: int, seed: int = 0) -> float:
    """Gymnasium vector env stepping with uniform random actions and nothing else."""
    env = get_env(env_name)
    venv = make_vector_env(env, num_envs, autoreset="same")
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps // num_envs):
        venv.step(rng.uniform(-1, 1, (num_envs, env.act_dim)).astype(np.float32))
    dt = time.perf_counter() - t0
    venv.close()
    return (steps // num_envs) * num_envs / dt


def bench_collect(
    env_name: str = "hopper", num_envs: int = 8, transitions: int = 50_000, repeats: int = 3
) -> dict:
    """collect() with the uniform policy and with a SAC-sized actor (2×256, sampled actions),
    against raw stepping of the same vector env; medians of interleaved repeats."""
    env = get_env(env_name)
    torch.manual_seed(0)
    actor = TanhGaussianActor(env.obs_dim, env.act_dim)
    times: dict[str, list[float]] = {"raw": [], "collect_random": [], "collect_sac_actor": []}
    for r in range(repeats):
        times["raw"].append(raw_steps_per_s(env_name, num_envs, transitions, seed=r))
        for name, policy in (
            ("collect_random", uniform_random_policy(env.act_dim, r)),
            ("collect_sac_actor", actor.numpy_policy(np.random.default_rng(r))),
        ):
            t0 = time.perf_counter()
            collect(env, policy, transitions, seed=r, num_envs=num_envs)
            times[name].append(transitions / (time.perf_counter() - t0))
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {
        "env_id": env.env_id,
        "num_envs": num_envs,
        "transitions": transitions,
        "repeats": repeats,
        "steps_per_s": med,
        "runs": times,
        "ratio_random": med["collect_random"] / med["raw"],
        "ratio_sac_actor": med["collect_sac_actor"] / med["raw"],
    }
