"""Target-return sweeps: one trained model at many targets, E episodes each, one batched rollout.

What a sweep writes, and how it is read back, is in sweepdir.py (torch-free).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from dtbench.device import kernels_name, pick_device, use_bf16
from dtbench.errors import UserError
from dtbench.evaluate.policy import TrainedPolicy, load_policy
from dtbench.evaluate.rollout import check_env, run_slots
from dtbench.evaluate.sweepdir import Sweep, summarize
from dtbench.evaluate.targets import parse_targets
from dtbench.models.config import reads_history
from dtbench.provenance import command_line, package_versions, utc_now


def run_sweep(
    run: Path,
    targets: str | None = None,
    episodes: int = 10,
    seed: int = 0,
    device: str = "auto",
    bf16: str = "auto",
    max_steps: int | None = None,
    progress=None,
    policy: TrainedPolicy | None = None,
    step: int | None = None,
) -> Sweep:
    """Evaluate the run's model (final weights, else latest checkpoint) at every target.

    Episode e of every target resets with seed `seed + e`: all targets, and all models swept
    with the same seed, start from the same E initial states.
    """
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    dev = pick_device(device)
    policy = policy or load_policy(run, device="cpu", step=step)
    env = check_env(policy)
    data = policy.meta["dataset"]
    tgts = parse_targets(targets, env, data["return_min"], data["return_max"])
    slot_targets = np.repeat(tgts, episodes)
    slot_episode = np.tile(np.arange(episodes), len(tgts))
    slot_seeds = seed + slot_episode
    half = use_bf16(bf16, dev)
    t0 = time.perf_counter()
    res = run_slots(
        policy,
        slot_targets,
        slot_seeds,
        device=str(dev),
        bf16=half,
        max_steps=max_steps,
        progress=progress,
    )
    wall = time.perf_counter() - t0
    table = summarize(
        tgts,
        slot_targets,
        res.returns,
        res.lengths,
        res.terminated,
        env,
        data["return_max"],
        data["return_mean"],
    )
    eps = pd.DataFrame(
        {
            "target": slot_targets,
            "episode": slot_episode,
            "seed": slot_seeds,
            "return": res.returns,
            "normalized": env.normalize(res.returns),
            "length": res.lengths,
            "terminated": res.terminated,
        }
    )
    if res.history_mean is not None:  # EDT: the history length it chose, per episode
        eps["history_mean"] = res.history_mean
    cfg = policy.config
    protocol = {
        "run": str(Path(run).resolve()),
        "model": cfg.model.model,
        "context": cfg.model.context,
        "reads_history": reads_history(policy.model),
        "timestep_embedding": cfg.model.timestep_embedding,
        "residual": cfg.model.residual,
        "train_seed": cfg.seed,
        "train_steps": step if step is not None else policy.meta.get("steps_done", cfg.steps),
        "checkpoint": policy.checkpoint,
        "env_id": env.env_id,
        "dataset_level": data["level"],
        "dataset_fingerprint": data["fingerprint"],
        "dataset_best_return": data["return_max"],
        "dataset_mean_return": data["return_mean"],
        "targets_spec": targets or "default",
        "targets": [float(t) for t in tgts],
        "episodes_per_target": episodes,
        "reset_seeds": f"{seed}..{seed + episodes - 1} (episode e uses seed {seed}+e, "
        "the same for every target)",
        "ref_min": env.ref_min,
        "ref_max": env.ref_max,
        "ref_source": "D4RL d4rl/infos.py (gym v2 envs)",
        "max_episode_steps": max_steps or env.max_episode_steps,
        "precision": "bf16 weights" if half else "fp32",
        **({"bf16_kernels": kernels_name(dev, half)} if half else {}),
        "device": str(dev),
        "engine": "batched (one forward per env step for all live slots)",
        "history": (
            "elastic: the length with the highest estimated return at each step "
            "(episodes.csv history_mean)"
            if res.history_mean is not None
            else f"the last min(t+1, K={cfg.model.context}) steps"
        ),
        "ci": "95% percentile bootstrap of the mean over episodes, 10,000 resamples, seed 0",
        "wall_s": wall,
        "env_steps": int(res.lengths.sum()),
        "env_steps_per_s": float(res.lengths.sum() / max(wall, 1e-9)),
        "created_at": utc_now(),
        "command_line": command_line(),
        "package_versions": package_versions(),
    }
    return Sweep(protocol, table, eps)
