import numpy as np
import pytest

from dtbench.data.format import Trajectories
from dtbench.data.sampler import SegmentSampler, returns_to_go, state_stats, top_episodes
from dtbench.errors import UserError


def episodes(lengths, rewards=None):
    n = sum(lengths)
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(n, bool)
    terminals[ends] = True
    obs = np.repeat(np.arange(n, dtype=np.float32)[:, None], 11, axis=1)
    return Trajectories(
        obs,
        np.ones((n, 3), np.float32) * 0.5,
        np.arange(n, dtype=np.float32) if rewards is None else rewards,
        terminals,
        np.zeros(n, bool),
        env_id="Hopper-v5",
        level="random",
    )


def test_returns_to_go_exact():
    rtg = returns_to_go(np.array([1.0, 2, 3, 10, 20]), np.array([0, 3]), np.array([3, 2]))
    assert rtg.tolist() == [6.0, 5.0, 3.0, 30.0, 20.0]


def test_segments_stay_in_their_episode_and_pad_right():
    t = episodes([4, 10])
    mean, std = np.zeros(11, np.float32), np.ones(11, np.float32)
    s = SegmentSampler(t, context=5, rtg_scale=10.0, state_mean=mean, state_std=std, seed=0)
    b = s.sample(512)
    assert b.states.shape == (512, 5, 11) and b.rtg.shape == (512, 5, 1)
    m = b.mask.numpy()
    # valid steps form a prefix; padding is zero
    assert (np.diff(m.astype(int), axis=1) <= 0).all()
    assert (b.states.numpy()[~m] == 0).all() and (b.actions.numpy()[~m] == 0).all()
    rows = b.states.numpy()[..., 0]  # the row index was stored in the observation
    ts = b.timesteps.numpy()
    for i in range(512):
        r = rows[i, m[i]].astype(int)
        assert (np.diff(r) == 1).all()
        ep_start = 0 if r[0] < 4 else 4
        assert (r < (4 if ep_start == 0 else 14)).all()
        assert (ts[i, m[i]] == r - ep_start).all()
        rtg = np.array([t.rewards[j : (4 if ep_start == 0 else 14)].sum() for j in r]) / 10.0
        np.testing.assert_allclose(b.rtg.numpy()[i, m[i], 0], rtg, rtol=1e-6)
    # segments start at a uniformly drawn transition: episodes are drawn ∝ their length
    first = rows[:, 0]
    assert 0.18 < (first < 4).mean() < 0.40  # 4 of 14 transitions ≈ 0.29


def test_states_are_normalized_with_dataset_stats():
    t = episodes([6, 6])
    mean, std = state_stats(t.observations)
    np.testing.assert_allclose(mean, t.observations.mean(0))
    s = SegmentSampler(t, 3, 1000.0, mean, std, seed=1)
    b = s.sample(64)
    raw = b.states.numpy()[b.mask.numpy()] * std + mean
    assert np.allclose(raw, np.round(raw), atol=1e-4)


def test_top_percent_keeps_the_best_episodes():
    t = episodes([3, 3, 3, 3], rewards=np.repeat([1.0, 9.0, 5.0, 2.0], 3).astype(np.float32))
    assert top_episodes(t.episode_returns, 50).tolist() == [1, 2]
    assert top_episodes(t.episode_returns, 1).tolist() == [1]
    s = SegmentSampler(
        t,
        2,
        1.0,
        np.zeros(11, np.float32),
        np.ones(11, np.float32),
        episodes=top_episodes(t.episode_returns, 25),
        seed=0,
    )
    rows = s.sample(100).states.numpy()[:, 0, 0]
    assert set(rows.astype(int)) <= {3, 4, 5}
    with pytest.raises(UserError):
        top_episodes(t.episode_returns, 0)


def test_same_seed_same_batches_and_state_restores():
    t = episodes([8, 8])
    z, o = np.zeros(11, np.float32), np.ones(11, np.float32)
    a, b = SegmentSampler(t, 4, 1.0, z, o, seed=3), SegmentSampler(t, 4, 1.0, z, o, seed=3)
    assert np.array_equal(a.sample(16).states, b.sample(16).states)
    state = a.get_state()
    x = a.sample(16).states
    a.set_state(state)
    assert np.array_equal(a.sample(16).states, x)
