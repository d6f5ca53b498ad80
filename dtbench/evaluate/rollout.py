"""The batched evaluation engine: many (target, episode) slots, one forward pass per env step.

Every slot is one env with its own reset seed and target return. All slots start together
and step in lockstep, so at env step t every live slot holds exactly min(t+1, K) steps of
history: the model input is one dense slice `history[live, t-n+1 : t+1]`, placed at
positions 0..n-1 as in training (docs/models.md, "Data and padding"), and the action is read
at position n-1. Finished slots drop out of the batch and their envs are no longer stepped.

Gymnasium's vector envs would step finished sub-envs too (NEXT_STEP autoreset resets and
runs them; DISABLED refuses to step them), so the engine keeps the slots' envs itself and
steps only the live ones.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from dtbench.device import bf16_kernels
from dtbench.envs import EnvInfo, get_env, make_env
from dtbench.errors import UserError
from dtbench.evaluate.policy import TrainedPolicy


@dataclass
class EpisodeResults:
    """Per-slot outcomes, in slot order."""

    targets: np.ndarray  # (S,) raw target return of each slot
    seeds: np.ndarray  # (S,) reset seed of each slot
    returns: np.ndarray  # (S,) achieved undiscounted return
    lengths: np.ndarray  # (S,) episode length in steps
    terminated: np.ndarray  # (S,) bool: ended by the env (fell), not the time limit
    history_mean: np.ndarray | None = None  # (S,) elastic models: mean history length chosen


def check_env(policy: TrainedPolicy) -> EnvInfo:
    try:
        env = get_env(policy.env_id)
    except UserError:
        raise UserError(
            f"the run was trained on '{policy.env_id}', which dtbench cannot evaluate"
        ) from None
    m = policy.config.model
    if (m.obs_dim, m.act_dim) != (env.obs_dim, env.act_dim):
        raise UserError(
            f"the run's model has obs/action dims {m.obs_dim}/{m.act_dim} but "
            f"{env.env_id} has {env.obs_dim}/{env.act_dim}"
        )
    return env


class _Forward:
    """The policy's action for the last step of each history (`predict_last`).

    With bf16 the model runs on a bf16 copy of the weights rather than under autocast: at
    evaluation there is no fp32 master to keep, and skipping the casts makes a forward about
    1.5× faster on this CPU. On a CPU without bf16 in hardware its matmuls are emulated
    (dtbench.device.bf16_kernels).
    """

    def __init__(self, policy: TrainedPolicy, device: torch.device, bf16: bool) -> None:
        model = policy.model.eval()
        self.dtype = torch.bfloat16 if bf16 else torch.float32
        self.model = (copy.deepcopy(model) if bf16 else model).to(device, self.dtype)
        self.device = device
        self.kernels = functools.partial(bf16_kernels, device, bf16)
        # a model that picks its own history length at each step (EDT): `elastic_last`
        self.elastic = callable(getattr(model, "elastic_last", None))
        self.lengths: np.ndarray | None = None

    @torch.inference_mode()
    def __call__(self, states, actions, rtg, timesteps) -> np.ndarray:
        d, dt = self.device, self.dtype
        args = (
            torch.as_tensor(states, device=d, dtype=dt),
            torch.as_tensor(actions, device=d, dtype=dt),
            torch.as_tensor(rtg, device=d, dtype=dt),
            torch.as_tensor(timesteps, device=d),
        )
        with self.kernels():
            if self.elastic:
                out, lengths = self.model.elastic_last(*args)
                self.lengths = lengths.cpu().numpy()
            else:
                out = self.model.predict_last(*args)
        return out.float().cpu().numpy()


def run_slots(
    policy: TrainedPolicy,
    targets: np.ndarray,
    seeds: np.ndarray,
    device: str = "cpu",
    bf16: bool = False,
    max_steps: int | None = None,
    env_factory: Callable[[], object] | None = None,
    progress=None,
) -> EpisodeResults:
    """Roll out one episode per slot, slot i aiming at `targets[i]` from reset seed `seeds[i]`.

    `max_steps` caps episodes below the env's limit (tests); `env_factory` replaces the
    registry's env (a scripted env in tests). The RTG starts at the target and is decremented
    by each reward; states use the run's mean/std and returns its RTG scale.
    """
    env_info = check_env(policy) if env_factory is None else None
    targets = np.asarray(targets, np.float64)
    seeds = np.asarray(seeds, np.int64)
    n_slots = len(targets)
    horizon = max_steps or (env_info.max_episode_steps if env_info else 1000)
    k = policy.config.model.context
    obs_dim, act_dim = policy.config.model.obs_dim, policy.config.model.act_dim
    forward = _Forward(policy, torch.device(device), bf16)
    mean, std, scale = policy.state_mean, policy.state_std, policy.rtg_scale

    envs = [env_factory() if env_factory else make_env(env_info) for _ in range(n_slots)]
    states = np.zeros((n_slots, horizon, obs_dim), np.float32)
    actions = np.zeros((n_slots, horizon, act_dim), np.float32)
    rtg = np.zeros((n_slots, horizon, 1), np.float32)
    returns = np.zeros(n_slots)
    lengths = np.zeros(n_slots, np.int64)
    terminated = np.zeros(n_slots, bool)
    history = np.zeros(n_slots)  # elastic models: the history lengths chosen, summed
    live = np.arange(n_slots)
    for i, env in enumerate(envs):
        obs, _ = env.reset(seed=int(seeds[i]))
        states[i, 0] = (obs - mean) / std
    rtg_now = targets.copy()
    rtg[:, 0, 0] = rtg_now / scale
    task = progress.add_task("sweep", total=n_slots) if progress else None
    try:
        for t in range(horizon):
            n = min(t + 1, k)
            window = slice(t - n + 1, t + 1)
            steps = np.tile(np.arange(t - n + 1, t + 1), (len(live), 1))
            act = forward(states[live, window], actions[live, window], rtg[live, window], steps)
            if not np.isfinite(act).all():
                bad = int(live[np.flatnonzero(~np.isfinite(act).all(axis=1))[0]])
                raise UserError(
                    f"the model produced a non-finite action at step {t} "
                    f"(target {targets[bad]:.1f}, seed {seeds[bad]})"
                )
            actions[live, t] = act
            if forward.elastic:
                history[live] += forward.lengths
            done = np.zeros(len(live), bool)
            for j, i in enumerate(live):
                obs, r, term, trunc, _ = envs[i].step(act[j])
                returns[i] += r
                rtg_now[i] -= r
                lengths[i] = t + 1
                if term or trunc or t + 1 == horizon:
                    done[j] = True
                    terminated[i] = bool(term)
                elif t + 1 < horizon:
                    states[i, t + 1] = (obs - mean) / std
                    rtg[i, t + 1, 0] = rtg_now[i] / scale
            if done.any() and task is not None:
                progress.update(task, advance=int(done.sum()))
            live = live[~done]
            if len(live) == 0:
                break
    finally:
        for env in envs:
            env.close()
    chosen = history / np.maximum(lengths, 1) if forward.elastic else None
    return EpisodeResults(targets, seeds, returns, lengths, terminated, chosen)


def run_serial(
    policy: TrainedPolicy,
    target: float,
    seed: int,
    max_steps: int | None = None,
    env_factory: Callable[[], object] | None = None,
) -> tuple[float, int]:
    """One episode, batch 1, history kept as growing torch tensors: the way common DT code
    evaluates (kzl/decision-transformer `evaluate_episode_rtg`). The baseline of
    `dtbench bench eval` and the reference the batched engine is tested against."""
    env_info = check_env(policy) if env_factory is None else None
    env = env_factory() if env_factory else make_env(env_info)
    horizon = max_steps or (env_info.max_episode_steps if env_info else 1000)
    model = policy.model.eval()
    k = policy.config.model.context
    mean = torch.as_tensor(policy.state_mean)
    std = torch.as_tensor(policy.state_std)
    act_dim = policy.config.model.act_dim
    obs, _ = env.reset(seed=int(seed))
    states = torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1)
    actions = torch.zeros((0, act_dim))
    rtg = torch.tensor([[target / policy.rtg_scale]], dtype=torch.float32)
    timesteps = torch.zeros(1, dtype=torch.long)
    total, length = 0.0, 0
    try:
        for t in range(horizon):
            actions = torch.cat([actions, torch.zeros((1, act_dim))])
            with torch.no_grad():
                pred = model(
                    ((states - mean) / std)[-k:][None],
                    actions[-k:][None],
                    rtg[-k:][None],
                    timesteps[-k:][None],
                )[0, -1]
            actions[-1] = pred
            obs, r, term, trunc, _ = env.step(pred.numpy())
            total += float(r)
            length = t + 1
            if term or trunc:
                break
            states = torch.cat([states, torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1)])
            rtg = torch.cat([rtg, rtg[-1:] - float(r) / policy.rtg_scale])
            timesteps = torch.cat([timesteps, torch.tensor([t + 1])])
    finally:
        env.close()
    return total, length
