"""The behaviour learner: Stable-Baselines3's SAC with RL-zoo settings, resumable.

A training directory holds:

    WORK/sac.zip             SB3 model (actor, critics, optimizers, entropy coefficient)
    WORK/replay.pkl          SB3 replay buffer: every transition the learner saw, in order
    WORK/evals.csv           step, return_mean, return_std, episodes, wall_s
    WORK/snapshots/STEP.safetensors   the actor at each evaluation (what collect rolls out)
    WORK/state.json          recipe, steps done, wall time

Checkpoints (the first two files and state.json) are written every `checkpoint_every` steps
by write-then-rename; `train_behavior` on an existing directory continues from the last one.
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dtbench.behavior.policy import TanhGaussianActor, actor_from_sb3, save_actor
from dtbench.envs import EnvInfo, make_env
from dtbench.errors import UserError
from dtbench.provenance import package_versions, utc_now


@dataclass(frozen=True)
class SACRecipe:
    """SB3 / RL-zoo SAC settings for MuJoCo locomotion (REFERENCE §5)."""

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


def _make_hooks(*args):
    """The SB3 callback (defined here so that SB3 is imported only when training)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Hooks(BaseCallback):
        def __init__(
            self, work: Path, recipe: SACRecipe, env: EnvInfo, state: dict, progress
        ) -> None:
            super().__init__()
            self.work, self.recipe, self.env, self.state = work, recipe, env, state
            self.progress = progress
            self.task = None
            self.t0 = time.perf_counter()
            self.wall0 = state.get("wall_s", 0.0)
            self.last_eval = float("nan")

        def _on_training_start(self) -> None:
            if self.progress is not None:
                self.task = self.progress.add_task(
                    f"SAC {self.env.name}",
                    total=self.recipe.total_steps,
                    completed=self.num_timesteps,
                    ret=float("nan"),
                    sps=0.0,
                )
            self.t_mark, self.n_mark = time.perf_counter(), self.num_timesteps

        def _on_step(self) -> bool:
            n = self.num_timesteps
            if n % self.recipe.eval_every == 0:
                self._evaluate(n)
            if n % self.recipe.checkpoint_every == 0:
                self._checkpoint(n)
            if self.task is not None and n % 500 == 0:
                now = time.perf_counter()
                sps = (n - self.n_mark) / max(now - self.t_mark, 1e-9)
                self.t_mark, self.n_mark = now, n
                self.progress.update(self.task, completed=n, ret=self.last_eval, sps=sps)
            return True

        def _evaluate(self, n: int) -> None:
            actor = actor_from_sb3(self.model)
            mean, std = evaluate_actor(actor, self.env, self.recipe.eval_episodes, seed=10_000 + n)
            self.last_eval = mean
            save_actor(actor, self.work / "snapshots" / f"{n:08d}.safetensors")
            append_eval(self.work, n, mean, std, self.recipe.eval_episodes, self.wall())

        def wall(self) -> float:
            return self.wall0 + time.perf_counter() - self.t0

        def _checkpoint(self, n: int) -> None:
            _atomic(self.work / "sac.zip", lambda p: self.model.save(p))
            _atomic(self.work / "replay.pkl", lambda p: self.model.save_replay_buffer(p))
            self.state.update(steps_done=n, wall_s=self.wall(), updated_at=utc_now())
            _write_json(self.work / "state.json", self.state)

    return Hooks(*args)


def _atomic(path: Path, write) -> None:
    # SB3 appends suffixes to some paths; write to a suffix-preserving temporary name
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    write(tmp)
    os.replace(tmp, path)


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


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


def train_behavior(
    env: EnvInfo, work: Path, recipe: SACRecipe | None = None, progress=None
) -> dict:
    """Train (or continue training) the SAC learner in `work` up to the recipe's steps."""
    try:
        from stable_baselines3 import SAC
    except ImportError:
        raise UserError(
            "training behaviour policies needs stable-baselines3: pip install 'dtbench[behavior]'"
        ) from None
    work = Path(work)
    state_path = work / "state.json"
    if state_path.exists():
        state = json.loads(state_path.read_text())
        saved = SACRecipe(**{**state["recipe"], "net_arch": tuple(state["recipe"]["net_arch"])})
        if recipe is not None and recipe.total_steps != saved.total_steps:
            saved = SACRecipe(**{**asdict(saved), "total_steps": recipe.total_steps})
        recipe = saved
    else:
        recipe = recipe or SACRecipe()
        work.mkdir(parents=True, exist_ok=True)
        state = {
            "env_id": env.env_id,
            "recipe": asdict(recipe),
            "steps_done": 0,
            "wall_s": 0.0,
            "created_at": utc_now(),
            "package_versions": package_versions(),
        }
    state["recipe"] = asdict(recipe)
    torch.set_num_threads(recipe.threads)
    gym_env = make_env(env)
    if (work / "sac.zip").exists():
        model = SAC.load(work / "sac.zip", env=gym_env, device="cpu")
        model.load_replay_buffer(work / "replay.pkl")
        _trim_evals(work, model.num_timesteps)
    else:
        model = SAC(
            "MlpPolicy",
            gym_env,
            learning_rate=recipe.learning_rate,
            buffer_size=recipe.buffer_size,
            batch_size=recipe.batch_size,
            tau=recipe.tau,
            gamma=recipe.gamma,
            learning_starts=recipe.learning_starts,
            policy_kwargs={"net_arch": list(recipe.net_arch)},
            seed=recipe.seed,
            device="cpu",
            verbose=0,
        )
    remaining = recipe.total_steps - model.num_timesteps
    hooks = _make_hooks(work, recipe, env, state, progress)
    if remaining > 0:
        model.learn(remaining, callback=hooks, reset_num_timesteps=False)
        hooks._checkpoint(model.num_timesteps)
    return state


def append_eval(work: Path, n: int, mean: float, std: float, episodes: int, wall: float) -> None:
    """One row of a learner's evals.csv (step, return_mean, return_std, episodes, wall_s)."""
    path = work / "evals.csv"
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["step", "return_mean", "return_std", "episodes", "wall_s"])
        w.writerow([n, f"{mean:.3f}", f"{std:.3f}", episodes, f"{wall:.1f}"])


def _trim_evals(work: Path, step: int) -> None:
    """Evaluations logged after the checkpoint are redone by the resumed run."""
    path = work / "evals.csv"
    if not path.exists():
        return
    rows = list(csv.reader(path.read_text().splitlines()))
    keep = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= step]
    path.write_text("\n".join(",".join(r) for r in keep) + "\n")
