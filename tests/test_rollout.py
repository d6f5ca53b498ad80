import numpy as np
import pytest
import torch
from torch import nn

from dtbench.errors import UserError
from dtbench.evaluate.policy import TrainedPolicy, load_policy
from dtbench.evaluate.rollout import run_serial, run_slots
from dtbench.train.config import resolve_config

K, SCALE = 3, 10.0


class ToyEnv:
    """Scripted env: reward at step t is 1 + 0.5 t; an episode from seed s lasts 3 + s % 5
    steps and terminates; obs[0] is the step index. Records the actions it receives."""

    def __init__(self, log):
        self.log = log

    def reset(self, seed):
        self.seed, self.t, self.done = seed, 0, False
        return self._obs(), {}

    def _obs(self):
        o = np.zeros(11)
        o[0] = self.t
        return o

    def step(self, action):
        assert not self.done, "stepped after the episode ended"
        self.log.setdefault(self.seed, []).append(np.asarray(action).copy())
        r = 1.0 + 0.5 * self.t
        self.t += 1
        self.done = self.t >= 3 + self.seed % 5
        return self._obs(), r, self.done, False, {}

    def close(self):
        pass


class Probe(nn.Module):
    """Echoes its inputs as the action: (R̂ at the last position, its timestep, the number
    of positions it was given)."""

    def forward(self, states, actions, rtg, timesteps):
        b, n, _ = states.shape
        out = torch.stack(
            [rtg[..., 0], timesteps.float(), torch.full((b, n), float(n)) + 0 * states[..., 0]],
            dim=-1,
        )
        return out

    def predict_last(self, *inputs):
        return self.forward(*inputs)[:, -1]


def probe_policy(model=None):
    cfg = resolve_config("smoke", "dt", 11, 3, {"context": K})
    return TrainedPolicy(
        model or Probe(),
        cfg,
        "Hopper-v5",
        np.zeros(11, np.float32),
        np.ones(11, np.float32),
        SCALE,
        "test",
        {},
    )


def expected_return(seed, horizon=100):
    length = min(3 + seed % 5, horizon)
    return sum(1.0 + 0.5 * t for t in range(length)), length


def test_rtg_decrement_done_masking_and_lengths():
    log = {}
    seeds = np.array([0, 1, 2, 3, 4, 7])
    targets = np.array([50.0, 40.0, 30.0, 20.0, 10.0, 5.0])
    res = run_slots(probe_policy(), targets, seeds, env_factory=lambda: ToyEnv(log), max_steps=100)
    for i, s in enumerate(seeds):
        ret, length = expected_return(int(s))
        assert res.lengths[i] == length and res.returns[i] == pytest.approx(ret)
        assert res.terminated[i]
        acts = np.array(log[int(s)])
        assert len(acts) == length  # never stepped after its end
        rewards = 1.0 + 0.5 * np.arange(length)
        seen_rtg = (targets[i] - np.concatenate([[0], np.cumsum(rewards)[:-1]])) / SCALE
        np.testing.assert_allclose(acts[:, 0], seen_rtg, rtol=1e-6)
        np.testing.assert_array_equal(acts[:, 1], np.arange(length))  # timestep of last pos
        np.testing.assert_array_equal(acts[:, 2], np.minimum(np.arange(length) + 1, K))


def test_max_steps_caps_episodes_as_truncations():
    res = run_slots(
        probe_policy(), np.array([9.0]), np.array([4]), env_factory=lambda: ToyEnv({}), max_steps=2
    )
    assert res.lengths.tolist() == [2] and not res.terminated[0]
    assert res.returns[0] == pytest.approx(1.0 + 1.5)


def test_serial_loop_matches_on_the_toy_env():
    for seed in (0, 3):
        ret, length = run_serial(
            probe_policy(), 30.0, seed, env_factory=lambda: ToyEnv({}), max_steps=100
        )
        assert (ret, length) == pytest.approx(expected_return(seed))


def test_non_finite_actions_are_a_user_error():
    class NaNModel(Probe):
        def forward(self, *a):
            return super().forward(*a) * float("nan")

    with pytest.raises(UserError, match="non-finite action at step 0"):
        run_slots(
            probe_policy(NaNModel()),
            np.array([1.0]),
            np.array([0]),
            env_factory=lambda: ToyEnv({}),
            max_steps=10,
        )


@pytest.mark.parametrize("model", ["dt", "ddt", "bc", "rvs"])
def test_batched_engine_matches_the_serial_loop_on_hopper(smoke_runs, model):
    policy = load_policy(smoke_runs[model])
    targets = np.array([100.0, 100.0, 2000.0, 3600.0])
    seeds = np.array([0, 1, 0, 5])
    res = run_slots(policy, targets, seeds, bf16=False, max_steps=80)
    for i in range(len(targets)):
        ret, length = run_serial(policy, float(targets[i]), int(seeds[i]), max_steps=80)
        assert res.lengths[i] == length
        assert res.returns[i] == pytest.approx(ret, rel=1e-4)


def test_same_seeds_same_results(smoke_runs):
    policy = load_policy(smoke_runs["dt"])
    a = run_slots(policy, np.array([500.0, 1000.0]), np.array([3, 4]), bf16=False, max_steps=50)
    b = run_slots(policy, np.array([500.0, 1000.0]), np.array([3, 4]), bf16=False, max_steps=50)
    np.testing.assert_array_equal(a.returns, b.returns)
