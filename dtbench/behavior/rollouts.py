"""Vectorized data collection: run a policy in a Gymnasium vector env, keep whole episodes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dtbench.envs import EnvInfo, make_vector_env

# policy(observations (E, obs_dim) float32) -> actions (E, act_dim)
Policy = Callable[[np.ndarray], np.ndarray]


def rollout_transitions(
    env: EnvInfo,
    policy: Policy,
    transitions: int,
    seed: int,
    num_envs: int = 8,
    progress=None,
    description: str = "collect",
    episodes: int | None = None,
) -> dict[str, np.ndarray]:
    """Roll `policy` out until `transitions` steps of finished episodes exist; return flat arrays.
    With `episodes`, until that many episodes have finished, all kept whole (NeoRL's budgets
    count trajectories); `transitions` is then ignored.

    Sub-env i is reset with seed `seed + i`. Episodes are ordered by the step at which they
    finished (ties by sub-env index), so the result depends only on the seed, the policy and
    `num_envs`. The episode that crosses the budget is cut there and marked a timeout.
    The vector env autoresets in SAME_STEP mode: the true final observation comes from
    `info["final_obs"]` and the reset step is never recorded as a transition.
    """
    if episodes is not None:
        if episodes <= 0:
            raise ValueError("episodes must be positive")
        transitions = np.iinfo(np.int64).max
    elif transitions <= 0:
        raise ValueError("transitions must be positive")
    venv = make_vector_env(env, num_envs, autoreset="same")
    steps: list[tuple[np.ndarray, ...]] = []
    finished: list[tuple[int, int, int]] = []  # (env index, start step, end step) inclusive
    ep_start = np.zeros(num_envs, dtype=np.int64)
    done_steps = 0
    total = episodes if episodes is not None else transitions
    task = progress.add_task(description, total=total) if progress else None
    try:
        obs, _ = venv.reset(seed=seed)
        t = 0
        while (len(finished) < episodes) if episodes is not None else done_steps < transitions:
            act = np.asarray(policy(obs.astype(np.float32)), dtype=np.float32)
            nobs, rew, term, trunc, info = venv.step(act)
            real_next = nobs.copy()
            for i in np.flatnonzero(term | trunc):
                real_next[i] = info["final_obs"][i]
                finished.append((int(i), int(ep_start[i]), t))
                done_steps += t - int(ep_start[i]) + 1
                ep_start[i] = t + 1
            # a step that is both terminated and truncated is a terminal
            steps.append((obs, act, rew, term, trunc & ~term, real_next))
            if task is not None:
                got = len(finished) if episodes is not None else done_steps
                progress.update(task, completed=min(got, total))
            obs = nobs
            t += 1
    finally:
        venv.close()
    if episodes is not None:  # the first `episodes` to finish, whole
        first = sorted(finished, key=lambda e: (e[2], e[0]))[:episodes]
        transitions = sum(end - start + 1 for _, start, end in first)
    return _assemble(steps, finished, transitions)


def _assemble(steps, finished, transitions: int) -> dict[str, np.ndarray]:
    """Gather the finished episodes, in finishing order, into flat arrays of length N."""
    obs, act, rew, term, trunc, nxt = (np.stack(x) for x in zip(*steps, strict=True))
    # order: by end step, then env index
    finished.sort(key=lambda e: (e[2], e[0]))
    rows_t, rows_e = [], []
    total = 0
    for env_i, start, end in finished:
        length = min(end - start + 1, transitions - total)
        rows_t.append(np.arange(start, start + length))
        rows_e.append(np.full(length, env_i))
        total += length
        if total >= transitions:
            break
    ti, ei = np.concatenate(rows_t), np.concatenate(rows_e)
    out = {
        "observations": obs[ti, ei].astype(np.float32),
        "actions": act[ti, ei].astype(np.float32),
        "rewards": rew[ti, ei].astype(np.float32),
        "terminals": term[ti, ei].astype(bool),
        "timeouts": trunc[ti, ei].astype(bool),
        "next_observations": nxt[ti, ei].astype(np.float32),
    }
    # The budget may cut the last episode short: that is a truncation.
    if not (out["terminals"][-1] or out["timeouts"][-1]):
        out["timeouts"][-1] = True
    return out
