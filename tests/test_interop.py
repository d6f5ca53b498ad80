import h5py
import numpy as np
import pytest

from dtbench.data.format import load, save
from dtbench.data.interop import export_minari, import_any, read_d4rl
from dtbench.errors import UserError


def write_d4rl(path, n=25, obs_dim=11, act_dim=3, *, rewards_2d=True, next_obs=False):
    """A D4RL-layout file: float64, (N,1) rewards, episodes ending at 10 (terminal) and 20
    (timeout), and a last episode of 5 steps with neither flag."""
    rng = np.random.default_rng(0)
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    terminals[9] = True
    timeouts[19] = True
    with h5py.File(path, "w") as f:
        f["observations"] = rng.normal(size=(n, obs_dim))
        f["actions"] = rng.uniform(-1, 1, size=(n, act_dim))
        f["rewards"] = np.ones((n, 1) if rewards_2d else n)
        f["terminals"] = terminals
        f["timeouts"] = timeouts
        if next_obs:
            f["next_observations"] = rng.normal(size=(n, obs_dim))
        f["infos/qpos"] = rng.normal(size=(n, 6))
        f["metadata/algorithm"] = "SAC"
        f["metadata/iteration"] = 7
    return path


def test_d4rl_import_converts_and_closes_the_last_episode(tmp_path):
    t = read_d4rl(write_d4rl(tmp_path / "hopper_medium_replay-v2.hdf5"))
    assert t.env_id == "Hopper-v5" and t.level == "medium-replay"
    assert t.observations.dtype == np.float32 and t.rewards.shape == (25,)
    assert t.episode_lengths.tolist() == [10, 10, 5]
    assert t.terminals.tolist().count(True) == 1
    assert t.timeouts[19] and t.timeouts[24]
    assert t.attrs["imported_last_episode_cut"] is True
    assert t.attrs["source_metadata"] == {"algorithm": "SAC", "iteration": 7}
    assert t.next_observations is None


def test_d4rl_import_with_1d_rewards_and_next_obs(tmp_path):
    t = read_d4rl(write_d4rl(tmp_path / "x.hdf5", rewards_2d=False, next_obs=True), env="hopper")
    assert t.next_observations.shape == (25, 11)
    assert t.level == "unknown"


def test_d4rl_import_needs_env_when_dims_are_ambiguous(tmp_path):
    path = write_d4rl(tmp_path / "data.hdf5", obs_dim=17, act_dim=6)
    with pytest.raises(UserError, match=r"fits halfcheetah and walker2d\): pass --env"):
        read_d4rl(path)
    assert read_d4rl(path, env="walker2d").env_id == "Walker2d-v5"
    with pytest.raises(UserError, match="obs dim 17.*Hopper-v5 expects 11"):
        read_d4rl(path, env="hopper")


def test_d4rl_import_rejects_broken_files(tmp_path):
    path = write_d4rl(tmp_path / "hopper.hdf5")
    with h5py.File(path, "r+") as f:
        del f["actions"]
        f["actions"] = np.zeros((24, 3))
    with pytest.raises(UserError, match="unequal lengths"):
        read_d4rl(path)
    with h5py.File(path, "r+") as f:
        del f["actions"]
    with pytest.raises(UserError, match="lacks the 'actions' array"):
        read_d4rl(path)
    with h5py.File(path, "r+") as f:
        f["actions"] = np.full((25, 3), np.nan)
    with pytest.raises(UserError, match="NaN or inf"):
        read_d4rl(path)


def test_minari_export_opens_in_minari_and_round_trips(tmp_path, monkeypatch, hopper_random):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    t = load(hopper_random)
    out = tmp_path / "minari" / "dtbench" / "hopper" / "random-v0"
    export_minari(t, out, "dtbench/hopper/random-v0")
    assert (out / "data" / "metadata.json").is_file() and (
        out / "data" / "main_data.hdf5"
    ).is_file()
    ds = minari.load_dataset("dtbench/hopper/random-v0")
    assert ds.total_episodes == t.num_episodes and ds.total_steps == t.num_transitions
    for i in (0, t.num_episodes - 1):
        ep = ds[i]
        s, n = t.episode_starts[i], t.episode_lengths[i]
        np.testing.assert_array_equal(ep.observations[:-1], t.observations[s : s + n])
        np.testing.assert_array_equal(ep.observations[-1], t.next_observations[s + n - 1])
        np.testing.assert_array_equal(ep.actions, t.actions[s : s + n])
        np.testing.assert_array_equal(ep.rewards, t.rewards[s : s + n])
        np.testing.assert_array_equal(ep.terminations, t.terminals[s : s + n])
        np.testing.assert_array_equal(ep.truncations, t.timeouts[s : s + n])
    # back into dtbench's format, by directory and by id
    for source in (str(out), "dtbench/hopper/random-v0"):
        back = import_any(source)
        assert back.env_id == "Hopper-v5" and back.level == "random"
        for key in (
            "observations",
            "actions",
            "rewards",
            "terminals",
            "timeouts",
            "next_observations",
        ):
            np.testing.assert_array_equal(getattr(back, key), getattr(t, key))


def test_cli_import_export(cli, tmp_path, monkeypatch, hopper_random):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    r = cli("export", hopper_random, "--format", "minari")
    assert r.code == 0, r.err
    assert (
        tmp_path / "root" / "dtbench" / "hopper" / "random-v0" / "data" / "metadata.json"
    ).exists()
    r = cli("export", hopper_random, "--format", "minari")
    assert r.code == 2 and "--force" in r.err
    assert cli("export", hopper_random, "--format", "minari", "--force").code == 0
    r = cli("export", hopper_random, "--format", "parquet")
    assert r.code == 2 and "unknown export format" in r.err
    out = tmp_path / "back.hdf5"
    r = cli("import", "dtbench/hopper/random-v0", "--out", out)
    assert r.code == 0, r.err
    assert load(out).num_transitions == 3000
    d4rl = write_d4rl(tmp_path / "hopper_expert-v2.hdf5")
    r = cli("import", d4rl, "--out", tmp_path / "e.hdf5")
    assert r.code == 0 and load(tmp_path / "e.hdf5").level == "expert"
    r = cli("import", tmp_path / "nothing-here")
    assert r.code == 2 and "neither a file" in r.err
    (tmp_path / "t.hdf5").write_text("x")
    r = cli("import", tmp_path / "t.hdf5")
    assert r.code == 2 and "not an HDF5 file" in r.err


def test_imported_file_saves_and_loads(tmp_path):
    t = read_d4rl(write_d4rl(tmp_path / "hopper_medium-v2.hdf5"))
    back = load(save(t, tmp_path / "out.hdf5"))
    assert back.attrs["imported_format"] == "d4rl"
    assert back.episode_lengths.tolist() == [10, 10, 5]
