"""Stable-Baselines3's SAC with the same recipe: the reference learner, resumable.

A training directory holds, beside the files of every learner (recipe.py):

    WORK/sac.zip             SB3 model (actor, critics, optimizers, entropy coefficient)
    WORK/replay.pkl          SB3 replay buffer: every transition the learner saw, in order

Checkpoints (these two files and state.json) are written every `checkpoint_every` steps
by write-then-rename; `train_behavior` on an existing directory continues from the last one.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import torch

from dtbench.behavior.policy import actor_from_sb3, save_actor
from dtbench.behavior.recipe import SACRecipe, append_eval, evaluate_actor, trim_evals
from dtbench.envs import EnvInfo, make_env
from dtbench.errors import UserError
from dtbench.fsutil import read_json, write_json, write_with
from dtbench.provenance import package_versions, utc_now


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
                self.checkpoint(n)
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

        def checkpoint(self, n: int) -> None:
            write_with(self.work / "sac.zip", self.model.save)
            write_with(self.work / "replay.pkl", self.model.save_replay_buffer)
            self.state.update(steps_done=n, wall_s=self.wall(), updated_at=utc_now())
            write_json(self.work / "state.json", self.state)

    return Hooks(*args)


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
        state = read_json(state_path)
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
        trim_evals(work, model.num_timesteps)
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
        hooks.checkpoint(model.num_timesteps)
    return state
