"""`dtbench bench collect`: data-collection throughput against raw vector-env stepping."""

from __future__ import annotations

import time

import numpy as np
import torch

from dtbench.behavior.levels import uniform_random_policy
from dtbench.behavior.policy import TanhGaussianActor
from dtbench.behavior.rollouts import rollout_transitions
from dtbench.envs import get_env, make_vector_env
from dtbench.errors import UserError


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
    """rollout_transitions() with the uniform policy and a SAC-sized actor (2×256, sampled actions),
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
            rollout_transitions(env, policy, transitions, seed=r, num_envs=num_envs)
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


class _Clock:
    """A stand-in for rich's Progress that records (step, time) at each update."""

    def __init__(self) -> None:
        self.marks: list[tuple[int, float]] = []

    def add_task(self, *args, **kwargs) -> int:
        return 0

    def update(self, task, completed: int, **kwargs) -> None:
        self.marks.append((completed, time.perf_counter()))


def _dtbench_rate(names: list[str], warm: int, steps: int, bf16: bool) -> float:
    """Learner updates/s (env steps × learners) of a dtbench group, after `warm` steps."""
    import tempfile
    from pathlib import Path

    from dtbench.behavior.recipe import SACRecipe
    from dtbench.behavior.train import train_group

    recipe = SACRecipe(
        total_steps=warm + steps, learning_starts=warm, eval_every=10**9, checkpoint_every=10**9
    )
    clock = _Clock()
    every = max(1, steps // 10)  # timed from the first mark after warm-up: >= 90% of steps
    with tempfile.TemporaryDirectory() as d:
        envs = [get_env(n) for n in names]
        train_group(
            envs, [Path(d) / n for n in names], recipe, clock, bf16=bf16, progress_every=every
        )
    after = [m for m in clock.marks if m[0] > warm]
    if len(after) < 2:
        raise UserError(f"{steps} learner steps after {warm} are too few to time: give at least 2")
    (n0, t0), (n1, t1) = after[0], after[-1]
    return (n1 - n0) * len(names) / (t1 - t0)


def _sb3_rate(name: str, warm: int, steps: int) -> float | None:
    try:
        from stable_baselines3 import SAC
    except ImportError:
        return None
    from dtbench.envs import make_env

    torch.set_num_threads(1)
    model = SAC("MlpPolicy", make_env(get_env(name)), learning_starts=warm, seed=0, device="cpu")
    model.learn(warm + 500)
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def bench_learner(env_name: str = "hopper", steps: int = 2000, warm: int = 1000) -> dict:
    """SAC updates/s (one gradient step per env step, batch 256, 2×256 nets, one thread):
    SB3's SAC against dtbench's learner alone (fp32, bf16) and in a group of the three envs."""
    from dtbench.behavior.learner import fast_bf16_available

    rates: dict[str, float | None] = {"sb3": _sb3_rate(env_name, warm, steps)}
    rates["dtbench_fp32"] = _dtbench_rate([env_name], warm, steps, bf16=False)
    if fast_bf16_available():
        rates["dtbench_bf16"] = _dtbench_rate([env_name], warm, steps, bf16=True)
        trio = ["hopper", "halfcheetah", "walker2d"]
        rates["dtbench_bf16_group3"] = _dtbench_rate(trio, warm, steps, bf16=True)
    base = rates["sb3"]
    return {
        "env_id": get_env(env_name).env_id,
        "steps": steps,
        "updates_per_s": rates,
        "ratio_vs_sb3": {k: v / base for k, v in rates.items() if base and v} if base else {},
    }
