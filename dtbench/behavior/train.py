"""Training a group of dtbench SAC learners in lockstep, resumable from their checkpoints.

Each learner owns its directory (recipe.py's files, plus `checkpoint.pt`: its slice of the
weights and Adam moments, and `replay.npz`: every transition it stored, in order). A group
resumes from its learners' checkpoints; its learners must share one recipe and have the same
steps done.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from dtbench.behavior.learner import LEARNER_NAME, LearnerGroup, fast_bf16_available
from dtbench.behavior.policy import save_actor
from dtbench.behavior.recipe import SACRecipe, append_eval, evaluate_actor, trim_evals
from dtbench.data.format import TRANSITION_KEYS
from dtbench.envs import EnvInfo, make_env
from dtbench.errors import UserError
from dtbench.fsutil import read_json, save_torch, write_json
from dtbench.provenance import package_versions, simulation_versions, utc_now


def read_replay(work: Path, until_step: int) -> dict[str, np.ndarray]:
    """The first `until_step` transitions a dtbench learner stored, in order."""
    path = Path(work) / "replay.npz"
    with np.load(path) as z:
        n = len(z["rewards"])
        if n < until_step:
            raise UserError(
                f"{path} holds {n} transitions, fewer than the {until_step} seen before "
                "the medium snapshot"
            )
        return {k: z[k][:until_step].copy() for k in TRANSITION_KEYS}


def _pad(x: np.ndarray, width: int) -> np.ndarray:
    return np.pad(x, (0, width - len(x)))


def train_group(
    envs: list[EnvInfo],
    works: list[Path],
    recipe: SACRecipe | None = None,
    progress=None,
    bf16: bool | None = None,
    eval_every: int | None = None,
    progress_every: int = 500,
) -> list[dict]:
    """Train (or continue) one SAC learner per (env, work dir), in lockstep, to the recipe's
    total steps. Every learner in a group has the same recipe and the same steps done.
    `progress` (a rich Progress) is updated every `progress_every` steps and at the end."""
    works = [Path(w) for w in works]
    if len({str(w.resolve()) for w in works}) != len(works):
        raise UserError("each learner of a group needs its own directory")
    states, steps_done = [], []
    for env, work in zip(envs, works, strict=True):
        st = work / "state.json"
        if st.exists():
            state = read_json(st)
            if state.get("learner") != LEARNER_NAME:
                raise UserError(f"{work} was trained by another learner ({state.get('learner')})")
            if state["env_id"] != env.env_id:
                raise UserError(f"{work} holds a {state['env_id']} learner, not {env.env_id}")
            saved = SACRecipe(**{**state["recipe"], "net_arch": tuple(state["recipe"]["net_arch"])})
            if recipe is not None:
                # what may change on resume: the budget, and how often to evaluate (evaluations
                # draw on none of the learner's random streams)
                kept = {"total_steps": recipe.total_steps}
                if eval_every is not None:
                    kept["eval_every"] = eval_every
                saved = SACRecipe(**{**asdict(saved), **kept})
            states.append((state, saved))
            steps_done.append(int(state["steps_done"]))
        else:
            r = recipe or SACRecipe()
            states.append(
                (
                    {
                        "env_id": env.env_id,
                        "learner": LEARNER_NAME,
                        "steps_done": 0,
                        "wall_s": 0.0,
                        "created_at": utc_now(),
                        "package_versions": package_versions(),
                    },
                    r,
                )
            )
            steps_done.append(0)
    recipes = {json.dumps(asdict(r), sort_keys=True) for _, r in states}
    if len(recipes) != 1:
        raise UserError("the learners of a group must share one recipe (seed included)")
    if len(set(steps_done)) != 1:
        raise UserError(
            "the learners of a group must have the same steps done to resume together, got "
            + ", ".join(f"{w.name}: {s}" for w, s in zip(works, steps_done, strict=True))
        )
    recipe = states[0][1]
    start = steps_done[0]
    bf16 = fast_bf16_available() if bf16 is None else bf16
    torch.set_num_threads(recipe.threads)
    group = LearnerGroup(envs, recipe, bf16)
    for k, (work, (state, _)) in enumerate(zip(works, states, strict=True)):
        work.mkdir(parents=True, exist_ok=True)
        state["recipe"] = asdict(recipe)
        state["bf16"] = bf16
        state["group"] = [e.name for e in envs]
        # each (re)start, with its group and precision: a run resumed at the same steps
        # with the same groups reproduces
        # replay_window: batches drawn from the last buffer_size transitions; segments
        # without it (before 2026-12-15) drew from every transition stored
        state.setdefault("segments", []).append(
            {
                "from_step": start,
                "group": state["group"],
                "bf16": bf16,
                "replay_window": recipe.buffer_size,
                "versions": simulation_versions(),
                "started_at": utc_now(),
            }
        )
        if start:
            group.load_slices(k, torch.load(work / "checkpoint.pt", weights_only=True))
            group.load_replay(k, work / "replay.npz")
            trim_evals(work, start)
    # the continuation is seeded from the step reached, so a resumed group is reproducible
    group.reseed(start)
    gym_envs = [make_env(e) for e in envs]
    obs = np.stack(
        [_pad(g.reset(seed=recipe.seed + start)[0], group.do) for k, g in enumerate(gym_envs)]
    ).astype(np.float32)
    tasks = []
    if progress is not None:
        for e in envs:
            tasks.append(
                progress.add_task(
                    f"SAC {e.name}",
                    total=recipe.total_steps,
                    completed=start,
                    ret=float("nan"),
                    sps=0.0,
                )
            )
    wall0 = [s["wall_s"] for s, _ in states]
    t0 = time.perf_counter()
    t_mark, n_mark = t0, start
    last_eval = [float("nan")] * len(envs)

    def checkpoint(n: int) -> None:
        for k, (work, (state, _)) in enumerate(zip(works, states, strict=True)):
            save_torch(work / "checkpoint.pt", group._slices(k))
            group.save_replay(k, work / "replay.npz")
            state.update(
                steps_done=n, wall_s=wall0[k] + time.perf_counter() - t0, updated_at=utc_now()
            )
            write_json(work / "state.json", state)

    for n in range(start + 1, recipe.total_steps + 1):
        act = group.random_actions() if n <= recipe.learning_starts else group.act(obs)
        next_obs = np.zeros_like(obs)
        rew = np.zeros(group.L, np.float32)
        term = np.zeros(group.L, bool)
        trunc = np.zeros(group.L, bool)
        for k, g in enumerate(gym_envs):
            o2, rew[k], term[k], trunc[k], _ = g.step(act[k, : group.act_dims[k]])
            next_obs[k] = _pad(o2, group.do)
        group.add(obs, act, rew, term, trunc, next_obs)
        obs = next_obs.copy()
        for k, g in enumerate(gym_envs):
            if term[k] or trunc[k]:
                obs[k] = _pad(g.reset()[0], group.do)
        if n > recipe.learning_starts:
            group.update()
        if n % recipe.eval_every == 0:
            for k, (env, work) in enumerate(zip(envs, works, strict=True)):
                actor = group.actor_of(k)
                mean, std = evaluate_actor(actor, env, recipe.eval_episodes, seed=10_000 + n)
                last_eval[k] = mean
                save_actor(actor, work / "snapshots" / f"{n:08d}.safetensors")
                append_eval(
                    work, n, mean, std, recipe.eval_episodes, wall0[k] + time.perf_counter() - t0
                )
        if n % recipe.checkpoint_every == 0 or n == recipe.total_steps:
            checkpoint(n)
        if tasks and (n % progress_every == 0 or n == recipe.total_steps):
            now = time.perf_counter()
            sps = (n - n_mark) / max(now - t_mark, 1e-9)
            t_mark, n_mark = now, n
            for task, ret in zip(tasks, last_eval, strict=True):
                progress.update(task, completed=n, ret=ret, sps=sps)
    for g in gym_envs:
        g.close()
    return [s for s, _ in states]
