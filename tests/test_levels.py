"""The learned levels at tiny sizes, with stand-in actors (random weights) and a synthetic
replay buffer: what is tested is the level logic, not the policies' quality."""

import json

import numpy as np
import pytest
import torch

from dtbench.behavior.levels import build_dataset
from dtbench.behavior.policy import TanhGaussianActor, load_actor, save_actor
from dtbench.data.format import load
from dtbench.envs import get_env
from dtbench.errors import UserError

HOPPER = get_env("hopper")


@pytest.fixture
def policies(tmp_path, monkeypatch):
    root = tmp_path / "policies"
    for i, name in enumerate(("medium", "expert")):
        torch.manual_seed(i)
        save_actor(TanhGaussianActor(11, 3, (32, 32)), root / "hopper" / f"{name}.safetensors")
    card = {
        "env_id": "Hopper-v5",
        "seed": 0,
        "medium": {"step": 50, "return_mean": 1000.0},
        "expert": {"step": 90, "return_mean": 3000.0},
    }
    (root / "hopper" / "card.json").write_text(json.dumps(card))
    monkeypatch.setenv("DTBENCH_POLICIES", str(root))
    return root


def test_actor_round_trip_and_sampling(tmp_path):
    torch.manual_seed(0)
    actor = TanhGaussianActor(11, 3, (16, 16))
    save_actor(actor, tmp_path / "a.safetensors")
    back = load_actor(tmp_path / "a.safetensors")
    obs = np.random.default_rng(0).normal(size=(5, 11)).astype(np.float32)
    det = back.numpy_policy(np.random.default_rng(0), deterministic=True)(obs)
    with torch.no_grad():
        np.testing.assert_allclose(det, np.tanh(actor(torch.as_tensor(obs))[0].numpy()), rtol=1e-6)
    a = back.numpy_policy(np.random.default_rng(1))(obs)
    b = back.numpy_policy(np.random.default_rng(1))(obs)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, det) and np.abs(a).max() <= 1.0


def test_medium_and_expert_roll_out_their_actor(policies):
    m = build_dataset(HOPPER, "medium", 400, seed=3, num_envs=4)
    e = build_dataset(HOPPER, "expert", 400, seed=3, num_envs=4)
    assert m.num_transitions == e.num_transitions == 400
    assert "sac-medium" in m.attrs["behavior_policy"] and m.attrs["behavior_policy_return"] == 1000
    assert m.attrs["measured_expert_return"] == 3000.0
    assert not np.array_equal(m.actions, e.actions)
    again = build_dataset(HOPPER, "medium", 400, seed=3, num_envs=4)
    np.testing.assert_array_equal(again.actions, m.actions)  # seeds reproduce
    other = build_dataset(HOPPER, "medium", 400, seed=4, num_envs=4)
    assert not np.array_equal(other.actions, m.actions)


def test_medium_expert_is_half_medium_then_half_expert(policies):
    me = build_dataset(HOPPER, "medium-expert", 601, seed=5, num_envs=4)
    m = build_dataset(HOPPER, "medium", 300, seed=5, num_envs=4)
    e = build_dataset(HOPPER, "expert", 301, seed=6, num_envs=4)
    assert me.num_transitions == 601 and me.attrs["medium_transitions"] == 300
    for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(me, key)[:300], getattr(m, key))
        np.testing.assert_array_equal(getattr(me, key)[300:], getattr(e, key))
    assert me.timeouts[299] or me.terminals[299]  # the halves never share an episode


def test_medium_expert_takes_a_matching_medium_as_its_first_half(policies, tmp_path, monkeypatch):
    import dtbench.behavior.levels as levels
    from dtbench.data.format import save

    fresh = build_dataset(HOPPER, "medium-expert", 601, seed=5, num_envs=4)
    save(build_dataset(HOPPER, "medium", 300, seed=5, num_envs=4), tmp_path / "m.hdf5")
    medium = load(tmp_path / "m.hdf5")  # as the study hands it over: read back from its file
    calls = []
    real = levels.rollout_transitions
    monkeypatch.setattr(
        levels, "rollout_transitions", lambda *a, **k: calls.append(a[3]) or real(*a, **k)
    )
    me = build_dataset(HOPPER, "medium-expert", 601, seed=5, num_envs=4, medium=medium)
    assert calls == [6]  # only the expert half (seed S+1) was rolled out
    for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(me, key), getattr(fresh, key))
    # a medium made another way is not taken: its half is rolled out again
    for other in (
        build_dataset(HOPPER, "medium", 300, seed=4, num_envs=4),
        build_dataset(HOPPER, "medium", 300, seed=5, num_envs=2),
        build_dataset(HOPPER, "medium", 299, seed=5, num_envs=4),
    ):
        calls.clear()
        again = build_dataset(HOPPER, "medium-expert", 601, seed=5, num_envs=4, medium=other)
        assert calls == [5, 6]
        np.testing.assert_array_equal(again.actions, fresh.actions)


def test_collect_takes_medium_experts_first_half_from_the_medium_file(policies, cli, tmp_path):
    home = tmp_path / "home" / "datasets"
    args = ("-n", 600, "--seed", 5, "--num-envs", 4)
    assert cli("collect", "hopper", "medium", "-n", 300, "--seed", 5, "--num-envs", 4).code == 0
    r = cli("collect", "hopper", "medium-expert", *args)  # finds the default medium file
    assert r.code == 0, r.err
    assert f"medium half: taken from {home / 'hopper-medium-v5.hdf5'}" in r.err
    me = load(home / "hopper-medium-expert-v5.hdf5")
    assert me.attrs["medium_half_from"].startswith("medium dataset collected 20")
    fresh = build_dataset(HOPPER, "medium-expert", 600, seed=5, num_envs=4)
    np.testing.assert_array_equal(me.observations, fresh.observations)
    # another seed's medium is not taken (its half is rolled out), and the file says so
    other = tmp_path / "other.hdf5"
    r = cli("collect", "hopper", "medium-expert", *args[:2], "--seed", 6, "-o", other)
    assert r.code == 0 and "medium half: rolled out; not the same collection as" in r.err
    assert "medium_half_from" not in load(other).attrs
    # --medium names the file; a missing one, or --medium for another level, is refused
    for extra, message in (
        (("hopper", "medium-expert", "--medium", tmp_path / "none.hdf5"), "no such file"),
        (("hopper", "expert", "--medium", other), "for medium-expert only"),
    ):
        r = cli("collect", *extra, *args, "-o", tmp_path / "x.hdf5")
        assert r.code == 2 and message in r.err and not (tmp_path / "x.hdf5").exists()
    r = cli(
        "collect",
        "hopper",
        "medium-expert",
        *args,
        "--medium",
        home / "hopper-medium-v5.hdf5",
        "-o",
        tmp_path / "y.hdf5",
    )
    assert r.code == 0 and "taken from" in r.err


def fake_learner(work, n=80):
    """An SB3 replay buffer whose transition i has observation[0] == i; episodes of 7 steps,
    every third one ending by timeout."""
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.save_util import save_to_pkl

    buf = ReplayBuffer(
        max(1000, n + 1), spaces.Box(-np.inf, np.inf, (11,)), spaces.Box(-1, 1, (3,)), device="cpu"
    )
    for i in range(n):
        obs = np.zeros((1, 11), np.float32)
        obs[0, 0] = i
        done = (i % 7) == 6
        timeout = done and (i // 7) % 3 == 2
        buf.add(
            obs,
            obs + 1,
            np.zeros((1, 3)),
            np.array([float(i)]),
            np.array([done]),
            [{"TimeLimit.truncated": timeout}],
        )
    work.mkdir(parents=True, exist_ok=True)
    save_to_pkl(work / "replay.pkl", buf)
    return work


def test_medium_replay_is_the_buffer_up_to_medium_in_order(policies, tmp_path):
    work = fake_learner(tmp_path / "learner")
    t = build_dataset(HOPPER, "medium-replay", None, learner_dir=work)
    assert t.num_transitions == 50  # the medium snapshot's step in the card
    np.testing.assert_array_equal(t.observations[:, 0], np.arange(50))
    np.testing.assert_array_equal(t.rewards, np.arange(50))
    ends = t.episode_starts + t.episode_lengths - 1
    assert ends[:-1].tolist() == [6, 13, 20, 27, 34, 41, 48]
    assert t.timeouts[20] and t.timeouts[41] and t.terminals[6] and not t.terminals[20]
    assert t.timeouts[49]  # the episode running at the medium step is cut: a timeout
    short = build_dataset(HOPPER, "medium-replay", 10, learner_dir=work)
    np.testing.assert_array_equal(short.observations[:, 0], np.arange(10))
    assert short.timeouts[-1]
    with pytest.raises(UserError, match="replay buffer"):
        build_dataset(HOPPER, "medium-replay", None, learner_dir=tmp_path / "nowhere")


def test_learned_levels_without_policies_say_how_to_get_them(tmp_path, monkeypatch):
    monkeypatch.setenv("DTBENCH_POLICIES", str(tmp_path / "none"))
    with pytest.raises(UserError, match="dtbench behavior train hopper"):
        build_dataset(HOPPER, "expert", 100)


def test_select_picks_expert_and_the_earliest_medium_in_band(tmp_path, monkeypatch):
    import dtbench.behavior.recipe as sac
    from dtbench.behavior.shipped import select_policies

    work = fake_learner(tmp_path / "learner", 3000)
    steps = [1000, 2000, 3000, 4000, 5000, 6000]
    train_eval = [100.0, 700.0, 1300.0, 2000.0, 3100.0, 2900.0]
    fresh = {1000: 90.0, 2000: 650.0, 3000: 1250.0, 4000: 1900.0, 5000: 3000.0, 6000: 3050.0}
    for s in steps:
        torch.manual_seed(s)
        save_actor(TanhGaussianActor(11, 3, (8, 8)), work / "snapshots" / f"{s:08d}.safetensors")
    rows = ["step,return_mean,return_std,episodes,wall_s"]
    rows += [f"{s},{r},1,10,1" for s, r in zip(steps, train_eval, strict=True)]
    (work / "evals.csv").write_text("\n".join(rows) + "\n")
    recipe = {"seed": 0, "total_steps": 6000}
    (work / "state.json").write_text(
        json.dumps({"recipe": recipe, "steps_done": 6000, "wall_s": 60.0})
    )
    calls = []

    def fake_eval(actor, env, episodes, seed, deterministic=False):
        step = seed - 20_000
        calls.append(step)
        return fresh[step], 10.0

    monkeypatch.setattr(sac, "evaluate_actor", fake_eval)
    card = select_policies(HOPPER, work, tmp_path / "out", episodes=20)
    assert card["expert"]["step"] == 6000  # best on fresh episodes, not on the training eval
    assert card["medium"]["step"] == 3000  # 1250 / 3050 = 0.41, the earliest in [1/3, 1/2]
    assert card["medium"]["fraction_of_expert"] == pytest.approx(1250 / 3050)
    assert (tmp_path / "out" / "expert.safetensors").is_file()
    assert json.loads((tmp_path / "out" / "card.json").read_text())["expert"]["episodes"] == 20
    replay = load(tmp_path / "out" / "replay.hdf5")  # what medium-replay is cut from
    assert replay.num_transitions == 3000 and card["replay"]["transitions"] == 3000
    np.testing.assert_array_equal(replay.observations[:, 0], np.arange(3000))


def test_medium_range_is_a_fraction_of_expert_and_in_the_normalized_band():
    from dtbench.behavior.shipped import medium_range

    lo, hi = medium_range(HOPPER, 2990.0)  # hopper: the fraction decides
    assert (lo, hi) == pytest.approx((2990 / 3, 2990 / 2))
    cheetah = get_env("halfcheetah")
    lo, hi = medium_range(cheetah, 6548.0)  # a third of expert is ~20 normalized here
    assert cheetah.normalize(lo) == pytest.approx(25.0) and hi == pytest.approx(3274.0)
    assert lo > 6548.0 / 3
    lo, hi = medium_range(cheetah, 4000.0)  # expert too weak for both: the fraction alone
    assert (lo, hi) == pytest.approx((4000 / 3, 2000.0))


def test_conservative_levels_count_whole_trajectories(policies, tmp_path):
    """NeoRL-style: the level's policy with its mean action w.p. 0.8 and a sample w.p. 0.2,
    a budget of whole episodes; a set without the policy says how to get it."""
    with pytest.raises(UserError, match="no conservative-medium policy"):
        build_dataset(HOPPER, "conservative-medium", None, trajectories=3, num_envs=2)
    torch.manual_seed(5)
    save_actor(
        TanhGaussianActor(11, 3, (32, 32)), policies / "hopper" / "conservative-medium.safetensors"
    )
    card = json.loads((policies / "hopper" / "card.json").read_text())
    card["conservative-medium"] = {"step": 40, "return_mean": 700.0, "fraction_of_expert": 0.5}
    (policies / "hopper" / "card.json").write_text(json.dumps(card))
    t = build_dataset(HOPPER, "conservative-medium", None, trajectories=7, seed=1, num_envs=3)
    assert t.num_episodes == 7 and t.attrs["trajectories"] == 7
    ends = t.terminals | t.timeouts
    lengths = t.episode_lengths
    assert (lengths[~t.terminals[t.episode_starts + lengths - 1]] == 1000).all()  # whole
    assert ends.sum() == 7 and "NeoRL" in t.attrs["behavior_policy"]
    again = build_dataset(HOPPER, "conservative-medium", None, trajectories=7, seed=1, num_envs=3)
    np.testing.assert_array_equal(again.actions, t.actions)
    with pytest.raises(UserError, match="not both"):
        build_dataset(HOPPER, "medium", 100, trajectories=3)
    with pytest.raises(UserError, match="--trajectories"):
        build_dataset(HOPPER, "medium-replay", None, trajectories=3)


def test_sample_prob_mixes_mean_and_sampled_actions():
    torch.manual_seed(0)
    actor = TanhGaussianActor(11, 3, (16, 16))
    obs = np.random.default_rng(0).normal(size=(400, 11)).astype(np.float32)
    det = actor.numpy_policy(np.random.default_rng(0), deterministic=True)(obs)
    none = actor.numpy_policy(np.random.default_rng(1), sample_prob=0.0)(obs)
    np.testing.assert_allclose(none, det, rtol=1e-6)
    mixed = actor.numpy_policy(np.random.default_rng(1), sample_prob=0.2)(obs)
    share = (~np.isclose(mixed, det).all(1)).mean()
    assert 0.12 < share < 0.28  # about one row in five takes a sample
