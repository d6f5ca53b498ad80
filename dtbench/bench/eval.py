"""`dtbench bench eval`: the batched engine against a serial batch-1 loop, same episodes."""

from __future__ import annotations

import time

import numpy as np
import torch

from dtbench.device import use_bf16
from dtbench.envs import get_env
from dtbench.evaluate.policy import TrainedPolicy
from dtbench.evaluate.rollout import run_serial, run_slots
from dtbench.models import build_model
from dtbench.train.config import resolve_config


def paper_policy(model: str, env_name: str = "hopper", seed: int = 0) -> TrainedPolicy:
    """A paper-size model with seeded random weights: throughput does not depend on training."""
    env = get_env(env_name)
    cfg = resolve_config("paper", model, env.obs_dim, env.act_dim, {"seed": seed})
    torch.manual_seed(seed)
    net = build_model(cfg.model).eval()
    return TrainedPolicy(
        net,
        cfg,
        env.env_id,
        np.zeros(env.obs_dim, np.float32),
        np.ones(env.obs_dim, np.float32),
        env.rtg_scale,
        "random init",
        {},
    )


def bench_eval(
    models=("dt", "ddt"),
    env_name: str = "hopper",
    n_targets: int = 10,
    episodes: int = 10,
    serial_episodes: int | None = None,
) -> dict:
    """env-steps/s of the batched engine (all targets × episodes at once) and of the serial
    loop (one episode at a time, fp32, as common DT code runs), on the same slots."""
    env = get_env(env_name)
    targets = np.repeat(np.linspace(env.ref_min, 1.2 * env.ref_max, n_targets), episodes)
    seeds = np.tile(np.arange(episodes), n_targets)
    bf16 = use_bf16("auto", torch.device("cpu"))
    n_serial = len(targets) if serial_episodes is None else min(serial_episodes, len(targets))
    pick = np.linspace(0, len(targets) - 1, n_serial).round().astype(int)
    out: dict = {}
    for name in models:
        policy = paper_policy(name, env_name)
        t0 = time.perf_counter()
        batched = run_slots(policy, targets, seeds, bf16=bf16)
        t_batched = time.perf_counter() - t0
        t0 = time.perf_counter()
        serial_steps = 0
        for i in pick:
            _, length = run_serial(policy, float(targets[i]), int(seeds[i]))
            serial_steps += length
        t_serial = time.perf_counter() - t0
        b_sps = float(batched.lengths.sum() / t_batched)
        s_sps = serial_steps / t_serial
        out[name] = {
            "batched_steps_per_s": b_sps,
            "serial_steps_per_s": s_sps,
            "ratio": b_sps / s_sps,
            "batched_env_steps": int(batched.lengths.sum()),
            "batched_seconds": t_batched,
            "serial_env_steps": serial_steps,
            "serial_episodes": n_serial,
            "mean_episode_length": float(batched.lengths.mean()),
            "batched_precision": "bf16 weights" if bf16 else "fp32",
            "serial_precision": "fp32",
        }
    out["_setup"] = {
        "env_id": env.env_id,
        "targets": n_targets,
        "episodes": episodes,
        "threads": torch.get_num_threads(),
    }
    return out
