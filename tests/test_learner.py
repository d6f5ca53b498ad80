"""dtbench's batched SAC learner at tiny sizes: group members are independent, padding is
inert, the actor it exports is the one it trains, runs reproduce and resume, and its replay
buffer feeds `behavior select` and `medium-replay`."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dtbench.behavior.learner import LearnerGroup
from dtbench.behavior.levels import build_dataset
from dtbench.behavior.recipe import SACRecipe
from dtbench.behavior.shipped import select_policies
from dtbench.behavior.train import read_replay, train_group
from dtbench.data.format import Trajectories, load
from dtbench.envs import get_env
from dtbench.provenance import package_versions

HOPPER, CHEETAH = get_env("hopper"), get_env("halfcheetah")
TINY = SACRecipe(
    total_steps=300,
    learning_starts=100,
    batch_size=32,
    net_arch=(32, 32),
    eval_every=100,
    eval_episodes=2,
    checkpoint_every=100,
)


def _fill(group: LearnerGroup, k: int, env, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    o, a = env.obs_dim, env.act_dim
    group.buf["observations"][k, :n, :o] = rng.normal(size=(n, o))
    group.buf["actions"][k, :n, :a] = rng.uniform(-1, 1, (n, a))
    group.buf["rewards"][k, :n] = rng.normal(size=n)
    group.buf["terminals"][k, :n] = rng.random(n) < 0.05
    group.buf["next_observations"][k, :n, :o] = rng.normal(size=(n, o))
    group.size[k] = n


def test_a_group_member_learns_as_it_would_alone():
    pair = LearnerGroup([HOPPER, CHEETAH], TINY, bf16=False, capacity=500)
    alone = LearnerGroup([HOPPER], TINY, bf16=False, capacity=500)
    _fill(pair, 0, HOPPER, 400, 1)
    _fill(pair, 1, CHEETAH, 400, 2)
    _fill(alone, 0, HOPPER, 400, 1)
    w0 = pair.actor.weights[0].detach().clone()
    for _ in range(5):
        pair.update()
        alone.update()
    a, b = pair._slices(0), alone._slices(0)
    for name in ("actor.weights.1", "critic.weights.1", "target.weights.2", "log_alpha"):
        torch.testing.assert_close(a[name], b[name], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(a["actor.weights.0"][:, :11], b["actor.weights.0"][:, :11])
    assert not torch.equal(pair.actor.weights[0], w0)  # it did learn
    assert (pair.actor.weights[0][0, 11:] == 0).all()  # hopper's padded obs rows stay zero
    assert pair.log_alpha[0].item() != pair.log_alpha[1].item()


def test_padded_action_outputs_get_no_gradient():
    pair = LearnerGroup([HOPPER, CHEETAH], TINY, bf16=False, capacity=500)
    _fill(pair, 0, HOPPER, 400, 1)
    _fill(pair, 1, CHEETAH, 400, 2)
    before = pair.actor.weights[-1].detach().clone()
    for _ in range(3):
        pair.update()
    after = pair.actor.weights[-1].detach()
    da = pair.da
    for cols in (slice(3, da), slice(da + 3, 2 * da)):  # hopper's padded mu and log-std
        assert (after[0][:, cols] == 0).all() and (before[0][:, cols] == 0).all()
    assert not torch.equal(after[0][:, :3], before[0][:, :3])
    assert not torch.equal(after[1], before[1])


def test_exported_actor_is_the_trained_policy():
    group = LearnerGroup([HOPPER, CHEETAH], TINY, bf16=False, capacity=100)
    obs = np.random.default_rng(0).normal(size=(2, 17)).astype(np.float32)
    obs[0, 11:] = 0
    with torch.no_grad():
        det, _ = group._pi(torch.as_tensor(obs).unsqueeze(1), deterministic=True)
        for k, env in enumerate((HOPPER, CHEETAH)):
            mu, _ = group.actor_of(k)(torch.as_tensor(obs[k : k + 1, : env.obs_dim]))
            torch.testing.assert_close(torch.tanh(mu)[0], det[k, 0, : env.act_dim])
    assert (det[0, 0, 3:] == 0).all()


def test_batches_come_from_the_last_buffer_size_transitions():
    """SB3's FIFO replay: past buffer_size, batches draw only the newest transitions (the
    arrays keep all); below it, the draws are the whole buffer's, as before the window."""
    small = replace(TINY, buffer_size=50, batch_size=4000)
    group = LearnerGroup([HOPPER, CHEETAH], small, bf16=False, capacity=500)
    _fill(group, 0, HOPPER, 400, 1)
    _fill(group, 1, CHEETAH, 30, 2)
    group.buf["rewards"][0, :400] = np.arange(400)
    group.buf["rewards"][1, :30] = np.arange(30)
    _, _, rew, _, _ = group._batch()
    assert rew[0].min() == 350 and rew[0].max() == 399  # the last 50 of 400, all of them hit
    assert rew[1].min() == 0 and rew[1].max() == 29  # 30 stored, fewer than the window
    wide = LearnerGroup([HOPPER], replace(small, buffer_size=10_000), bf16=False, capacity=500)
    _fill(wide, 0, HOPPER, 400, 1)
    narrow = LearnerGroup([HOPPER], replace(small, buffer_size=400), bf16=False, capacity=500)
    _fill(narrow, 0, HOPPER, 400, 1)
    torch.testing.assert_close(wide._batch()[0], narrow._batch()[0])  # window = size: same


def test_runs_reproduce_and_resume_from_checkpoints(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    train_group([HOPPER], [a], replace(TINY, total_steps=200), bf16=False)
    train_group([HOPPER], [b], replace(TINY, total_steps=200), bf16=False)
    ca, cb = torch.load(a / "checkpoint.pt"), torch.load(b / "checkpoint.pt")
    assert set(ca) == set(cb)
    for key in ca:  # same seed, same run, bit for bit
        torch.testing.assert_close(ca[key], cb[key], rtol=0, atol=0)
    first = read_replay(b, 200)
    np.testing.assert_array_equal(read_replay(a, 200)["actions"], first["actions"])
    train_group([HOPPER], [b], TINY, bf16=False)  # resumes at 200
    resumed = torch.load(b / "checkpoint.pt")
    assert not torch.equal(resumed["actor.weights.1"], cb["actor.weights.1"])
    state = json.loads((b / "state.json").read_text())
    assert state["steps_done"] == 300 and state["group"] == ["hopper"]
    evals = (b / "evals.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in evals[1:]] == ["100", "200", "300"]
    rb = read_replay(b, 300)
    for key, v in first.items():  # the stored past is kept...
        np.testing.assert_array_equal(rb[key][:199], v[:199])
    assert rb["timeouts"][199] or rb["terminals"][199]  # ...and the cut episode ends there


def test_replay_is_a_valid_trajectory_stream(tmp_path):
    train_group([HOPPER, CHEETAH], [tmp_path / "h", tmp_path / "c"], TINY, bf16=False)
    for env, d in ((HOPPER, "h"), (CHEETAH, "c")):
        r = read_replay(tmp_path / d, 300)
        assert r["observations"].shape == (300, env.obs_dim)
        assert r["actions"].shape == (300, env.act_dim)
        assert np.abs(r["actions"]).max() <= 1
        r["timeouts"][-1] |= ~r["terminals"][-1]
        t = Trajectories(**r, env_id=env.env_id, level="medium-replay")
        for s, n in zip(t.episode_starts, t.episode_lengths, strict=True):
            np.testing.assert_array_equal(
                t.next_observations[s : s + n - 1], t.observations[s + 1 : s + n]
            )
    with pytest.raises(Exception, match="fewer"):
        read_replay(tmp_path / "h", 301)


def test_groups_refuse_mismatched_learners(tmp_path):
    from dtbench.errors import UserError

    train_group([HOPPER], [tmp_path / "h"], replace(TINY, total_steps=100), bf16=False)
    with pytest.raises(UserError, match="same steps"):
        train_group([HOPPER, CHEETAH], [tmp_path / "h", tmp_path / "c"], TINY, bf16=False)
    with pytest.raises(UserError, match="own directory"):
        train_group([HOPPER, CHEETAH], [tmp_path / "x", tmp_path / "x"], TINY, bf16=False)


def test_select_ships_the_replay_prefix_and_medium_replay_uses_it(tmp_path, monkeypatch):
    work = tmp_path / "learner"
    train_group([HOPPER], [work], TINY, bf16=False)
    out = tmp_path / "policies" / "hopper"
    card = select_policies(HOPPER, work, out, episodes=2)
    assert card["learner"].startswith("dtbench SAC") and card["learner_group"] == ["hopper"]
    assert "dtbench behavior train hopper --seed 0" in card["retrain"]
    step = card["medium"]["step"]
    assert card["expert"]["step"] > step and card["replay"]["transitions"] == step
    shipped = load(out / "replay.hdf5")
    np.testing.assert_array_equal(shipped.actions, read_replay(work, step)["actions"])
    monkeypatch.setenv("DTBENCH_POLICIES", str(tmp_path / "policies"))
    monkeypatch.setenv("DTBENCH_HOME", str(tmp_path / "nohome"))  # no learner dir there
    t = build_dataset(HOPPER, "medium-replay", 50)
    np.testing.assert_array_equal(t.observations, shipped.observations[:50])
    assert t.timeouts[-1] or t.terminals[-1]
    assert t.attrs["replay_source"].endswith("replay.hdf5")


def test_cli_trains_and_rejects_bad_input(cli, tmp_path):
    work = tmp_path / "w"
    r = cli("behavior", "train", "hopper", "--steps", "60", "--work", work, "--precision", "fp32")
    assert r.code == 0, r.err
    assert json.loads((work / "state.json").read_text())["steps_done"] == 60
    assert len(read_replay(work, 60)["rewards"]) == 60
    for args in (
        ("hopper", "halfcheetah", "--work", work),
        ("hopper", "--learner", "mine"),
        ("hopper", "--precision", "fp16"),
        ("hopper", "hopper"),
        ("hopper", "--steps", "0"),
    ):
        r = cli("behavior", "train", *args)
        assert r.code == 2, (args, r.err)
        assert len(r.err.strip().splitlines()) == 1
    for args in (
        ("hopper", "--work", tmp_path / "none"),
        ("hopper", "--work", work, "--rule", "v9"),
    ):
        r = cli("behavior", "select", *args, "--out", tmp_path / "out")
        assert r.code == 2, (args, r.err)
        assert len(r.err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_sb3_learner_still_trains_and_resumes(tmp_path):
    pytest.importorskip("stable_baselines3")
    from dtbench.behavior.sb3 import train_behavior

    work = tmp_path / "sb3"
    recipe = replace(TINY, net_arch=(256, 256), batch_size=256, total_steps=200)
    train_behavior(HOPPER, work, recipe)
    train_behavior(HOPPER, work, replace(recipe, total_steps=300))
    assert json.loads((work / "state.json").read_text())["steps_done"] == 300
    assert [r.split(",")[0] for r in (work / "evals.csv").read_text().splitlines()[1:]] == [
        "100",
        "200",
        "300",
    ]
    assert len(read_replay_any(work, 300)["rewards"]) == 300


def read_replay_any(work, n):
    from dtbench.behavior.shipped import replay_transitions

    return replay_transitions(work, n)


@pytest.mark.slow
def test_learner_bench_measures_every_variant(monkeypatch):
    from dtbench.bench import collect as bench

    monkeypatch.setattr(bench, "_sb3_rate", lambda *a: 10.0)
    res = bench.bench_learner("hopper", steps=50, warm=50)  # timed from step 55 to 100
    rates = res["updates_per_s"]
    assert rates["sb3"] == 10.0 and rates["dtbench_fp32"] > 0
    assert res["ratio_vs_sb3"]["dtbench_fp32"] == pytest.approx(rates["dtbench_fp32"] / 10)


def test_rollout_actions_sample_the_current_policy():
    group = LearnerGroup([HOPPER, CHEETAH], TINY, bf16=False, capacity=100)
    obs = np.random.default_rng(0).normal(size=(2, 17)).astype(np.float32)
    obs[0, 11:] = 0
    group.rollout_rngs = [np.random.default_rng(7), np.random.default_rng(8)]
    got = group.act(obs)
    rngs = [np.random.default_rng(7), np.random.default_rng(8)]
    for k, env in enumerate((HOPPER, CHEETAH)):
        with torch.no_grad():
            mu, log_std = group.actor_of(k)(torch.as_tensor(obs[k : k + 1, : env.obs_dim]))
        eps = rngs[k].standard_normal(env.act_dim)
        want = np.tanh(mu[0].numpy() + np.exp(log_std[0].numpy()) * eps)
        np.testing.assert_allclose(got[k, : env.act_dim], want, rtol=1e-5, atol=1e-6)
    assert (got[0, 3:] == 0).all()
    with torch.no_grad():  # the numpy views follow in-place weight updates
        group.actor.biases[-1][0, 0, 0] += 50.0
    assert group.act(obs)[0, 0] > 0.99


def test_a_packed_learner_unpacks_to_the_same_replay_and_resumes_bit_for_bit(
    cli, tmp_path, monkeypatch
):
    """pack keeps the actions only; unpack re-simulates them (two segments: a resume in the
    middle), checks the hashes, and training continues exactly as from the original."""
    from dtbench.behavior.portable import pack, unpack
    from dtbench.errors import UserError

    home = tmp_path / "home"
    works = [home / "behavior" / "hopper-seed0", home / "behavior" / "halfcheetah-seed0"]
    train_group([HOPPER, CHEETAH], works, replace(TINY, total_steps=200), bf16=False)
    train_group([HOPPER, CHEETAH], works, TINY, bf16=False)  # a second segment from 200
    evals = (works[0] / "evals.csv").read_text()
    # an evaluation logged after the last checkpoint (a run stopped between the two)
    (works[0] / "evals.csv").write_text(evals + "350,1.0,0.0,2,9.9\n")
    for w in works:
        meta = pack(w, tmp_path / "packed" / w.name)
        assert meta["segments"] == [0, 200] and meta["steps_done"] == 300
    assert (tmp_path / "packed" / "hopper-seed0" / "evals.csv").read_text() == evals
    (works[0] / "evals.csv").write_text(evals)
    packed = tmp_path / "packed" / "halfcheetah-seed0"
    assert not (packed / "replay.npz").exists()
    assert (packed / "actions.npz").stat().st_size < 0.2 * (works[1] / "replay.npz").stat().st_size
    fresh = [tmp_path / "fresh" / w.name for w in works]
    for w, f in zip(works, fresh, strict=True):
        unpack(tmp_path / "packed" / w.name, f)
        a, b = read_replay(w, 300), read_replay(f, 300)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    train_group([HOPPER, CHEETAH], works, replace(TINY, total_steps=400), bf16=False)
    train_group([HOPPER, CHEETAH], fresh, replace(TINY, total_steps=400), bf16=False)
    for w, f in zip(works, fresh, strict=True):
        ca, cb = torch.load(w / "checkpoint.pt"), torch.load(f / "checkpoint.pt")
        for key in ca:
            torch.testing.assert_close(ca[key], cb[key], rtol=0, atol=0)
    # a rebuild that differs is refused, and an existing learner is never overwritten
    with np.load(packed / "actions.npz") as z:
        acts = z["actions"].copy()
    acts[5] += 0.01
    np.savez(packed / "actions.npz", actions=acts)
    with pytest.raises(UserError, match="re-simulating.*another MuJoCo"):
        unpack(packed, tmp_path / "other")
    assert not (tmp_path / "other").exists()
    # trained under another simulator: the error says which versions differ
    state = json.loads((packed / "state.json").read_text())
    assert state["segments"][-1]["versions"]["mujoco"] == package_versions()["mujoco"]
    state["segments"][-1]["versions"]["mujoco"] = "0.0.1"
    (packed / "state.json").write_text(json.dumps(state))
    with pytest.raises(UserError, match=r"trained under mujoco 0\.0\.1; this is mujoco "):
        unpack(packed, tmp_path / "other")
    with pytest.raises(UserError, match="already holds"):
        unpack(tmp_path / "packed" / "hopper-seed0", fresh[0])
    # the commands: pack into a folder, unpack into $DTBENCH_HOME
    r = cli("behavior", "pack", "hopper", "--out", tmp_path / "cli")  # home is tmp_path/home
    assert r.code == 0, r.err
    monkeypatch.setenv("DTBENCH_HOME", str(tmp_path / "h2"))
    r = cli("behavior", "unpack", tmp_path / "cli" / "hopper-seed0")
    assert r.code == 0, r.err
    assert (tmp_path / "h2" / "behavior" / "hopper-seed0" / "replay.npz").is_file()
    r = cli("behavior", "unpack", tmp_path / "nothing")
    assert r.code == 2 and "not a packed learner" in r.err


def test_medium_only_select_ships_medium_first_and_the_full_select_keeps_it(tmp_path, monkeypatch):
    """d4rl-match before the expert floor: medium and medium-replay ship, expert levels are
    refused with the learner's progress; the later full select keeps that medium and its
    replay even when the learner was packed (the medium's snapshot gone)."""
    from dtbench.behavior import shipped
    from dtbench.errors import UserError

    monkeypatch.setattr(shipped, "d4rl_medium_range", lambda env: (-1e9, 1e9))
    monkeypatch.setitem(shipped.EXPERT_FLOOR, "hopper", -1e9)
    work = tmp_path / "learner"
    train_group([HOPPER], [work], TINY, bf16=False)
    out = tmp_path / "policies" / "hopper"
    card = shipped.select_policies(
        HOPPER, work, out, episodes=2, rule="d4rl-match", medium_only=True
    )
    assert card["expert"] is None and card[shipped.PENDING]["learner_steps"] == 300
    assert set(card["files"]) == {"medium.safetensors", "replay.hdf5"}
    assert "--medium-only" in card["retrain"]
    monkeypatch.setenv("DTBENCH_POLICIES", str(tmp_path / "policies"))
    monkeypatch.setenv("DTBENCH_HOME", str(tmp_path / "nohome"))
    assert (
        build_dataset(HOPPER, "medium", 50).attrs["medium_policy_return"]
        == (card["medium"]["return_mean"])
    )
    assert build_dataset(HOPPER, "medium-replay", 50).num_transitions == 50
    for level in ("expert", "medium-expert"):
        with pytest.raises(UserError, match="no hopper expert yet"):
            build_dataset(HOPPER, level, 50)
    medium_file = (out / "medium.safetensors").read_bytes()
    step = card["medium"]["step"]
    for p in (work / "snapshots").glob("*.safetensors"):  # as a packed learner has them
        if int(p.stem) <= step:
            p.unlink()
    train_group([HOPPER], [work], replace(TINY, total_steps=500), bf16=False)
    full = shipped.select_policies(HOPPER, work, out, episodes=2, rule="d4rl-match")
    assert full["medium"]["step"] == step and full["expert"]["step"] > step
    assert full["medium"]["return_mean"] == card["medium"]["return_mean"]
    assert (out / "medium.safetensors").read_bytes() == medium_file
    assert set(full["files"]) == set(shipped.POLICY_FILES) and shipped.PENDING not in full
    assert (
        build_dataset(HOPPER, "expert", 50).attrs["expert_policy_return"]
        == (full["expert"]["return_mean"])
    )
    # selecting again (say after longer training) keeps the shipped medium and its replay
    replay = (out / "replay.hdf5").read_bytes()
    again = shipped.select_policies(HOPPER, work, out, episodes=2, rule="d4rl-match")
    assert again["medium"] == full["medium"] and (out / "replay.hdf5").read_bytes() == replay
    assert again["medium_selected_at"] == card["selected_at"]
    # ... but a card from another learner (another seed) is replaced, its medium selected anew
    (out / "card.json").write_text(json.dumps({**again, "seed": 7}))
    other = shipped.select_policies(HOPPER, work, out, episodes=2, rule="d4rl-match")
    assert other["seed"] == 0 and other["medium"]["step"] > step  # the old one's snapshot is gone


def _hand_set_learner(tmp_path, monkeypatch):
    """A tiny learner with 12 snapshots whose returns are set by hand: training evaluations
    4 × step in evals.csv, and a stand-in for the measurement (it reads the snapshot's step
    from its evaluation seed) that records its calls. Expert (300): 1,250 deterministic."""
    import shutil

    from dtbench.behavior import recipe, shipped

    monkeypatch.setattr(shipped, "d4rl_medium_range", lambda env: (-1e9, 1e9))
    monkeypatch.setitem(shipped.EXPERT_FLOOR, "hopper", -1e9)
    work = tmp_path / "learner"
    train_group([HOPPER], [work], TINY, bf16=False)
    steps = range(25, 301, 25)  # 12 snapshots; training evaluations 100, 200, ..., 1200
    for s in steps:
        src = work / "snapshots" / "00000100.safetensors"
        if s % 100:
            shutil.copy(src, work / "snapshots" / f"{s:08d}.safetensors")
    with open(work / "evals.csv", "w") as f:
        f.write("step,return_mean,return_std,episodes,wall_s\n")
        f.writelines(f"{s},{4.0 * s},1.0,2,0.0\n" for s in steps)
    det = {s: 4.0 * s + 50 for s in steps}
    det[25] = 0.25 * 1250  # exactly a quarter, but its training evaluation (100) is outside
    calls = []

    def fake(actor, env, episodes, seed, deterministic=False):
        step = seed - (30_000 if deterministic else 20_000)
        calls.append((step, deterministic))
        return (det[step], 5.0) if deterministic else (4.0 * step, 10.0 + step / 1000)

    monkeypatch.setattr(recipe, "evaluate_actor", fake)
    return work, det, calls


def test_conservative_levels_pick_the_nearest_deterministic_return_within_the_window(
    tmp_path, monkeypatch
):
    """NeoRL-style levels: for each fraction f, of the snapshots whose training evaluation lies
    in [0.4, 1.8] × f × the expert's deterministic return, the one whose deterministic return
    is nearest f × it; a snapshot outside the window is not picked even when it is nearer.
    The returns are set by hand (evals.csv and a stand-in for the measurement, which reads the
    snapshot's step from its evaluation seed); `progress` hears of every measurement."""
    from dtbench.behavior import shipped

    work, det, calls = _hand_set_learner(tmp_path, monkeypatch)
    said = []
    out = tmp_path / "out"
    card = shipped.select_policies(
        HOPPER, work, out, 2, "d4rl-match", conservative=True, progress=said.append
    )
    assert card["expert"]["step"] == 300 and card["expert_deterministic_return"] == 1250
    # low: want 312.5, window 125–562.5 → steps 50–125 (det 250, 350, 450, 550) → 75
    # medium: want 625 → 150 (det 650); high: want 937.5 → 225 (det 950)
    assert {lv: card[lv]["step"] for lv in shipped.CONSERVATIVE} == {
        "conservative-low": 75,
        "conservative-medium": 150,
        "conservative-high": 225,
    }
    for lv, f in shipped.CONSERVATIVE.items():
        c = card[lv]
        assert c["deterministic"] and c["target_fraction"] == f
        assert c["fraction_of_expert"] == pytest.approx(det[c["step"]] / 1250)
        assert card["files"][f"{lv}.safetensors"] == shipped.file_sha256(out / f"{lv}.safetensors")
    assert not any(s == 25 and d for s, d in calls)  # outside every window: never measured
    assert len(said) == len(calls) and said[-1].startswith(f"{len(calls)} snapshots measured")
    assert any("conservative-medium, candidate" in m for m in said)
    assert calls.count((300, True)) == 1  # the expert's, measured once for every use


def test_select_resumes_from_the_measurements_it_recorded(tmp_path, monkeypatch):
    """A selection stopped part-way measures again only what it had not measured; a snapshot
    whose file changed, or other package versions, are measured afresh."""
    from dtbench.behavior import shipped

    work, det, calls = _hand_set_learner(tmp_path, monkeypatch)
    args = dict(episodes=2, rule="d4rl-match", conservative=True)
    full = shipped.select_policies(HOPPER, work, tmp_path / "a", **args)
    n = len(calls)
    (work / shipped.Measurements.NAME).unlink()

    def stop_after(k):
        def progress(msg):
            if len([m for m in said if "measured" in m]) >= k:
                raise KeyboardInterrupt
            said.append(msg)

        return progress

    said = []
    with pytest.raises(KeyboardInterrupt):  # stopped after 7 measurements
        shipped.select_policies(HOPPER, work, tmp_path / "b", progress=stop_after(7), **args)
    del calls[:]
    said = []
    again = shipped.select_policies(HOPPER, work, tmp_path / "b", progress=said.append, **args)
    assert len(calls) == n - 8  # the 8th was measured before the stop, so recorded too
    assert "8 from an earlier run" in said[-1]
    for lv in ("expert", "medium", *shipped.CONSERVATIVE):
        assert again[lv] == full[lv]
    del calls[:]
    shipped.select_policies(HOPPER, work, tmp_path / "c", **args)
    assert calls == []  # everything recorded
    snap = work / "snapshots" / "00000150.safetensors"  # conservative-medium's pick
    snap.write_bytes((work / "snapshots" / "00000175.safetensors").read_bytes()[:-1] + b" ")
    shipped.select_policies(HOPPER, work, tmp_path / "d", **args)
    assert sorted(calls) == [(150, False), (150, True)]  # its medium and deterministic runs
    del calls[:]
    real = shipped.simulation_versions

    def other():
        return {**real(), "mujoco": "0.0"}

    monkeypatch.setattr(shipped, "simulation_versions", other)
    shipped.select_policies(HOPPER, work, tmp_path / "e", **args)
    assert len(calls) == n


def test_the_retrain_command_follows_the_segments_and_names_an_old_replay_window():
    """A member that went on alone from its group's checkpoint is retrained the same way:
    the group to the split, then alone; segments from before the replay-window fix that ran
    past buffer_size are named, since today's learner would train them differently."""
    from dtbench.behavior.shipped import _retrain_caveat, _retrain_command

    recipe = {"seed": 0, "eval_every": 2500, "buffer_size": 1000}
    group = {"group": ["halfcheetah", "walker2d"], "bf16": True}
    alone = {"group": ["halfcheetah"], "bf16": True}
    state = {
        "recipe": recipe,
        "group": ["halfcheetah"],
        "bf16": True,
        "steps_done": 3000,
        "segments": [
            {"from_step": 0, **group},
            {"from_step": 400, **group},
            {"from_step": 800, **alone},
            {"from_step": 2000, **alone, "replay_window": 1000},
        ],
    }
    cmd = _retrain_command(CHEETAH, state, "d4rl-match")
    assert cmd == (
        "dtbench behavior train halfcheetah walker2d --seed 0 --precision bf16 --eval-every "
        "2500 --steps 800 && dtbench behavior train halfcheetah --seed 0 --precision bf16 "
        "--eval-every 2500 --steps 3000 && dtbench behavior select halfcheetah --rule d4rl-match"
    )
    assert _retrain_caveat(state).startswith("steps 1,000–2,000 drew their batches from every")
    # a learner that never ran past its window without the fix: no caveat
    assert _retrain_caveat({**state, "steps_done": 900, "segments": state["segments"][:3]}) is None
    fixed = [{**s, "replay_window": 1000} for s in state["segments"]]
    assert _retrain_caveat({**state, "segments": fixed}) is None
