"""The shipped behaviour policies (datasets/policies/ENV/) and how they are chosen.

Each env's folder holds `expert.safetensors` and `medium.safetensors` (SAC actors, ~280 KB
each), `card.json` (the recipe, the training steps of each snapshot, seed, wall time, the
measured mean return and D4RL-normalized score of each, and the command that retrains them)
and `replay.hdf5`: the transitions the learner stored before the medium snapshot, in order,
as a dtbench dataset (gzip), which is what `medium-replay` is cut from.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from dtbench.behavior.policy import load_actor, save_actor
from dtbench.data.format import Trajectories, load, save
from dtbench.envs import EnvInfo
from dtbench.errors import UserError
from dtbench.fsutil import read_json, write_json
from dtbench.paths import policies_root
from dtbench.provenance import utc_now

MEDIUM_BAND = (1 / 3, 1 / 2)  # of the expert's return (docs/behavior.md)
MEDIUM_NORMALIZED = (25.0, 60.0)  # and D4RL-normalized, the band the shipped medium must meet
REEVAL_EPISODES = 20
CANDIDATES = 5


def read_card(env: EnvInfo) -> dict[str, Any]:
    path = policies_root() / env.name / "card.json"
    if not path.is_file():
        raise UserError(
            f"no behaviour policies for {env.name} in {path.parent}: train them with "
            f"`dtbench behavior train {env.name}` then `dtbench behavior select {env.name}`"
        )
    return read_json(path)


def load_level_actor(env: EnvInfo, which: str):
    card = read_card(env)
    return load_actor(policies_root() / env.name / f"{which}.safetensors"), card[which]


def medium_range(env: EnvInfo, expert_return: float) -> tuple[float, float]:
    """The raw returns a medium policy may have: [1/3, 1/2] of the expert's return, narrowed
    to [25, 60] D4RL-normalized. On halfcheetah a third of a 55-normalized expert is only
    ~20 normalized (its random reference is −280), so the normalized floor decides there;
    an empty range (an expert below 50 normalized) falls back to the fraction alone."""

    def raw(n: float) -> float:
        return env.ref_min + n / 100.0 * (env.ref_max - env.ref_min)

    lo = max(MEDIUM_BAND[0] * expert_return, raw(MEDIUM_NORMALIZED[0]))
    hi = min(MEDIUM_BAND[1] * expert_return, raw(MEDIUM_NORMALIZED[1]))
    if lo > hi:
        return MEDIUM_BAND[0] * expert_return, MEDIUM_BAND[1] * expert_return
    return lo, hi


def select_policies(
    env: EnvInfo, work: Path, out: Path | None = None, episodes: int = REEVAL_EPISODES
) -> dict[str, Any]:
    """Choose expert and medium from a learner's snapshots and write them with their card.

    expert: of the CANDIDATES snapshots with the best training-time evaluation, the one with
    the best mean return over `episodes` fresh stochastic episodes.
    medium: the earliest snapshot whose mean return over `episodes` episodes lies within
    [1/3, 1/2] of the expert's and within [25, 60] D4RL-normalized; if none does, the
    snapshot closest to the middle of that range.
    """
    from dtbench.behavior.recipe import evaluate_actor

    work = Path(work)
    evals_path = work / "evals.csv"
    if not evals_path.is_file():
        raise UserError(f"{work} holds no learner evaluations (evals.csv)")
    with open(evals_path) as f:
        evals = [(int(r["step"]), float(r["return_mean"])) for r in csv.DictReader(f)]
    state = read_json(work / "state.json")

    def snap(step: int) -> Path:
        return work / "snapshots" / f"{step:08d}.safetensors"

    def measure(step: int) -> tuple[float, float]:
        return evaluate_actor(load_actor(snap(step)), env, episodes, seed=20_000 + step)

    top = sorted(evals, key=lambda e: -e[1])[:CANDIDATES]
    measured = {step: measure(step) for step, _ in top}
    expert_step = max(measured, key=lambda s: measured[s][0])
    expert_ret = measured[expert_step][0]
    lo, hi = medium_range(env, expert_ret)
    medium_step = None
    closest = None
    for step, ret in sorted(evals):
        if step >= expert_step:
            break
        if not (0.2 * expert_ret <= ret <= 0.7 * expert_ret):
            continue  # far outside the band on the training evaluation: not worth measuring
        m = measured.get(step) or measure(step)
        measured[step] = m
        if lo <= m[0] <= hi:
            medium_step = step
            break
        gap = abs(m[0] - (lo + hi) / 2)
        if closest is None or gap < closest[0]:
            closest = (gap, step)
    if medium_step is None:
        if closest is None:
            raise UserError(f"no snapshot before step {expert_step} comes near a medium return")
        medium_step = closest[1]
    out = Path(out) if out else policies_root() / env.name
    out.mkdir(parents=True, exist_ok=True)
    card: dict[str, Any] = {
        "env_id": env.env_id,
        "learner": state.get(
            "learner", "stable-baselines3 SAC (MlpPolicy, 2×256 ReLU, tanh-Gaussian, auto entropy)"
        ),
        "learner_group": state.get("group", [env.name]),
        "learner_bf16": state.get("bf16", False),
        "learner_segments": state.get("segments", []),
        "recipe": state["recipe"],
        "seed": state["recipe"]["seed"],
        "learner_steps_total": state["steps_done"],
        "learner_wall_s": state["wall_s"],
        "selection": (
            f"expert: best of the {CANDIDATES} best-evaluated snapshots over "
            f"{episodes} fresh stochastic episodes; medium: earliest snapshot within "
            "[1/3, 1/2] of the expert's return and [25, 60] normalized "
            f"({lo:.0f}–{hi:.0f} here; else the closest to the middle)"
        ),
        "retrain": _retrain_command(env, state),
        "training_evaluations": [{"step": step, "return_mean": ret} for step, ret in sorted(evals)],
        "selected_at": utc_now(),
    }
    for name, step in (("expert", expert_step), ("medium", medium_step)):
        mean, std = measured[step]
        save_actor(load_actor(snap(step)), out / f"{name}.safetensors")
        card[name] = {
            "step": step,
            "return_mean": mean,
            "return_std": std,
            "episodes": episodes,
            "normalized": float(env.normalize(mean)),
            "fraction_of_expert": float(mean / expert_ret),
        }
    replay = replay_transitions(work, medium_step)
    if not (replay["terminals"][-1] or replay["timeouts"][-1]):
        replay["timeouts"][-1] = True  # the episode running at the medium step is cut there
    t = Trajectories(**replay, env_id=env.env_id, level="medium-replay")
    t.attrs = {
        "behavior_policy": f"sac learner's replay buffer up to the medium snapshot "
        f"(step {medium_step})",
        "learner": card["learner"],
        "seed": card["seed"],
    }
    save(t, out / "replay.hdf5", compress=True)
    card["replay"] = {"file": "replay.hdf5", "transitions": medium_step}
    write_json(out / "card.json", card)
    return card


def _retrain_command(env: EnvInfo, state: dict) -> str:
    seed = state["recipe"]["seed"]
    group = state.get("group")
    if group is None:  # an SB3 learner
        train = f"dtbench behavior train {env.name} --learner sb3 --seed {seed}"
    else:
        first = state.get("segments", [{}])[0]
        group = first.get("group", group)
        precision = "bf16" if first.get("bf16", state.get("bf16")) else "fp32"
        train = f"dtbench behavior train {' '.join(group)} --seed {seed} --precision {precision}"
    return f"{train} --steps {state['steps_done']} && dtbench behavior select {env.name}"


def shipped_replay(env: EnvInfo) -> Trajectories | None:
    """The shipped replay prefix of env's learner, if the policies folder has one."""
    path = policies_root() / env.name / "replay.hdf5"
    return load(path) if path.is_file() else None


def replay_transitions(work: Path, until_step: int) -> dict[str, np.ndarray]:
    """The first `until_step` transitions of the learner's replay buffer, in the order seen
    (dtbench's learner: replay.npz; an SB3 learner: replay.pkl)."""
    if (Path(work) / "replay.npz").is_file():
        from dtbench.behavior.train import read_replay

        return read_replay(work, until_step)
    from stable_baselines3.common.save_util import load_from_pkl

    path = Path(work) / "replay.pkl"
    if not path.is_file():
        raise UserError(f"medium-replay needs the learner's replay buffer {path}")
    buf = load_from_pkl(path)
    filled = buf.buffer_size if buf.full else buf.pos
    if buf.full or filled < until_step:
        raise UserError(
            f"{path} holds {filled} transitions in order, fewer than the "
            f"{until_step} seen before the medium snapshot"
        )
    sl = slice(0, until_step)
    dones = buf.dones[sl, 0].astype(bool)
    timeouts = buf.timeouts[sl, 0].astype(bool) & dones
    return {
        "observations": buf.observations[sl, 0].astype(np.float32),
        "actions": buf.actions[sl, 0].astype(np.float32),
        "rewards": buf.rewards[sl, 0].astype(np.float32),
        "terminals": dones & ~timeouts,
        "timeouts": timeouts,
        "next_observations": buf.next_observations[sl, 0].astype(np.float32),
    }
