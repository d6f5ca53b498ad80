"""The D4RL-style dataset levels (docs/behavior.md "The levels"): how each one is made."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dtbench.behavior.kernels import KERNEL_FREE, blas_core
from dtbench.behavior.rollouts import rollout_transitions
from dtbench.behavior.shipped import (
    CONSERVATIVE,
    DEFAULT_SET,
    env_dir,
    load_level_actor,
    read_card,
    replay_transitions,
    shipped_replay,
)
from dtbench.data.format import TRANSITION_KEYS, Trajectories
from dtbench.envs import EnvInfo, check_level
from dtbench.errors import UserError
from dtbench.paths import behavior_dir
from dtbench.provenance import command_line, package_versions, utc_now

MIXED_LEVELS = ("medium-expert", "medium-replay")  # budgets in transitions only
DEFAULT_TRAJECTORIES = 1000  # NeoRL's middle budget (100, 1,000, 10,000 trajectories)
NEORL_SAMPLE_PROB = 0.2  # NeoRL: the Gaussian's mean w.p. 0.8, a sample w.p. 0.2
# medium-replay: None = every transition seen before the medium snapshot
DEFAULT_TRANSITIONS: dict[str, int | None] = {"medium-expert": 2_000_000, "medium-replay": None}
DEFAULT_NUM_ENVS = 8


def default_transitions(level: str) -> int | None:
    return DEFAULT_TRANSITIONS.get(level, 1_000_000)


def uniform_random_policy(act_dim: int, seed: int):
    """Uniform actions in [-1, 1]^act_dim (the action box of all three envs)."""
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(-1.0, 1.0, size=(len(obs), act_dim)).astype(np.float32)


def _cut(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The first n transitions; an episode cut short becomes a timeout."""
    out = {k: v[:n].copy() for k, v in arrays.items()}
    if not (out["terminals"][-1] or out["timeouts"][-1]):
        out["timeouts"][-1] = True
    return out


def default_learner_dir(env: EnvInfo, seed: int = 0) -> Path:
    return behavior_dir(env.name, seed)


def _same_medium(medium: Trajectories | None, env: EnvInfo, n: int, attrs: dict) -> bool:
    """Whether `medium` is what medium-expert's first half would roll out: `attrs` are the
    medium-expert dataset's so far (seed, num_envs, policy set, card and BLAS kernels)."""
    if medium is None or medium.next_observations is None:
        return False
    a = medium.attrs
    return (
        medium.level == "medium"
        and medium.env_id == env.env_id
        and medium.num_transitions == n
        and "trajectories" not in a
        and all(a.get(k) == attrs[k] for k in ("seed", "num_envs", "policy_set"))
        and a.get("blas_core") == attrs.get("blas_core")  # dtbench.behavior.kernels
        and a.get("policy_card_sha256") == attrs["policy_card_sha256"]
    )


def build_dataset(
    env: EnvInfo,
    level: str,
    transitions: int | None,
    seed: int = 0,
    num_envs: int = DEFAULT_NUM_ENVS,
    progress=None,
    learner_dir: Path | None = None,
    policy_set: str = DEFAULT_SET,
    trajectories: int | None = None,
    medium: Trajectories | None = None,
) -> Trajectories:
    """Roll out the level's behaviour policy and return the dataset with its provenance.

    random: uniform actions. medium / expert: the shipped SAC actor, actions sampled from
    its tanh-Gaussian (as D4RL did). medium-expert: N/2 medium transitions (seed S) followed
    by N/2 expert ones (seed S+1). medium-replay: the first N transitions the learner saw
    before its medium snapshot (all of them by default), in the order it saw them.
    conservative-*: the set's NeoRL-style policy for the level, its mean action taken with
    probability 0.8 and a sampled one with 0.2, `trajectories` whole episodes (default
    1,000). `trajectories` also budgets random, medium and expert data in episodes.
    `medium`: a medium dataset this function made; medium-expert takes it as its first half
    when it was made with the same seed, N/2, `num_envs` and policies (rolling the half out
    again gives the same arrays), and rolls the half out otherwise.
    """
    check_level(level)
    if transitions is not None and trajectories is not None:
        raise UserError("give --transitions or --trajectories, not both")
    if trajectories is not None and (trajectories <= 0 or level in MIXED_LEVELS):
        raise UserError(
            f"--trajectories must be positive, for levels other than {', '.join(MIXED_LEVELS)}"
        )
    if level in CONSERVATIVE and transitions is None and trajectories is None:
        trajectories = DEFAULT_TRAJECTORIES
    n = default_transitions(level) if transitions is None else transitions
    if n is not None and n <= 0:
        raise UserError(f"--transitions must be positive, got {n}")
    desc = f"{env.name} {level}"
    attrs: dict = {"seed": seed, "num_envs": num_envs}
    if trajectories is not None:
        attrs["trajectories"] = trajectories
    roll = {"episodes": trajectories}
    if level not in KERNEL_FREE:  # the kernels its policies acted on
        attrs["blas_core"] = blas_core()
    if level != "random":  # which policies made it: set, card, and each policy's return
        card = read_card(env, policy_set)
        custom = os.environ.get("DTBENCH_POLICIES")
        attrs.update(
            policy_set=f"custom ({custom})" if custom else policy_set,
            policy_card_sha256=card["card_sha256"],
            medium_policy_return=card["medium"]["return_mean"],
        )
        if card.get("expert") is not None:  # a medium-only card has none yet
            attrs["expert_policy_return"] = card["expert"]["return_mean"]
    if level == "random":
        policy = uniform_random_policy(env.act_dim, seed)
        arrays = rollout_transitions(env, policy, n, seed, num_envs, progress, desc, **roll)
        attrs["behavior_policy"] = "uniform-random"
    elif level in ("medium", "expert"):
        actor, info = load_level_actor(env, level, policy_set)
        policy = actor.numpy_policy(np.random.default_rng(seed))
        arrays = rollout_transitions(env, policy, n, seed, num_envs, progress, desc, **roll)
        attrs.update(
            behavior_policy=f"sac-{level} (learner step {info['step']})",
            behavior_policy_return=info["return_mean"],
        )
    elif level in CONSERVATIVE:
        if level not in card:
            raise UserError(
                f"policy set '{policy_set}' has no {level} policy for {env.name}: select it "
                f"with `dtbench behavior select {env.name} --conservative`"
            )
        actor, info = load_level_actor(env, level, policy_set)
        rng = np.random.default_rng(seed)
        policy = actor.numpy_policy(rng, sample_prob=NEORL_SAMPLE_PROB)
        arrays = rollout_transitions(env, policy, n, seed, num_envs, progress, desc, **roll)
        attrs.update(
            behavior_policy=f"sac snapshot at step {info['step']}, mean action w.p. "
            f"{1 - NEORL_SAMPLE_PROB:g}, sampled w.p. {NEORL_SAMPLE_PROB:g} (NeoRL)",
            behavior_policy_return=info["return_mean"],
            behavior_policy_fraction_of_expert=info["fraction_of_expert"],
        )
    elif level == "medium-expert":
        parts = []
        for i, which in enumerate(("medium", "expert")):
            actor, info = load_level_actor(env, which, policy_set)
            size = n // 2 if i == 0 else n - n // 2
            if i == 0 and _same_medium(medium, env, size, attrs):
                parts.append({k: getattr(medium, k) for k in TRANSITION_KEYS})
                # the same arrays a rollout gives; said so only to tell where they came from
                made = medium.attrs.get("collected_at", "?")
                attrs["medium_half_from"] = f"medium dataset collected {made}"
            else:
                policy = actor.numpy_policy(np.random.default_rng(seed + i))
                parts.append(
                    rollout_transitions(
                        env, policy, size, seed + i, num_envs, progress, f"{desc} ({which})"
                    )
                )
            attrs[f"behavior_policy_{which}_return"] = info["return_mean"]
        arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        attrs.update(behavior_policy="sac-medium then sac-expert", medium_transitions=n // 2)
    else:  # medium-replay
        step = int(card["medium"]["step"])
        shipped = None if learner_dir else shipped_replay(env, policy_set)
        if shipped is not None:
            arrays = {k: getattr(shipped, k) for k in TRANSITION_KEYS}
            if arrays["next_observations"] is None:
                del arrays["next_observations"]  # optional in the format
            source = str(env_dir(env, policy_set) / "replay.hdf5")
        else:
            work = learner_dir or default_learner_dir(env, int(card["seed"]))
            arrays = replay_transitions(work, step)
            source = str(work)
        if len(arrays["rewards"]) < step:
            raise UserError(f"{source} holds fewer than the medium step's {step} transitions")
        # the episode running at the cut (the medium step, or N) becomes a timeout
        arrays = _cut(arrays, min(n or step, step))
        attrs.update(
            behavior_policy=f"sac replay buffer up to the medium snapshot (step {step})",
            replay_source=source,
        )
    if level != "random" and card.get("expert") is not None:
        attrs["measured_expert_return"] = card["expert"]["return_mean"]
    t = Trajectories(**arrays, env_id=env.env_id, level=level)
    attrs.update(
        behavior_return_mean=float(t.episode_returns.mean()),
        collected_at=utc_now(),
        command_line=command_line(),
        dtbench_version=package_versions()["dtbench"],
        package_versions=package_versions(),
    )
    if level == "random":
        attrs["measured_random_return"] = attrs["behavior_return_mean"]
    t.attrs = attrs
    return t
