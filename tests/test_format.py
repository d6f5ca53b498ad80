import h5py
import numpy as np
import pytest

from dtbench.data.format import Trajectories, load, save, summary
from dtbench.errors import UserError


def make_traj(n_eps=3, length=5, obs_dim=11, act_dim=3, seed=0) -> Trajectories:
    rng = np.random.default_rng(seed)
    n = n_eps * length
    terminals = np.zeros(n, bool)
    timeouts = np.zeros(n, bool)
    terminals[length - 1 :: length] = True
    terminals[-1], timeouts[-1] = False, True
    return Trajectories(
        rng.normal(size=(n, obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        np.arange(n, dtype=np.float32),
        terminals,
        timeouts,
        env_id="Hopper-v5",
        level="random",
        next_observations=rng.normal(size=(n, obs_dim)).astype(np.float32),
        attrs={"seed": 3, "package_versions": {"numpy": "x"}},
    )


def test_episode_index_and_returns():
    t = make_traj(n_eps=3, length=4)
    assert t.episode_starts.tolist() == [0, 4, 8]
    assert t.episode_lengths.tolist() == [4, 4, 4]
    assert t.episode_returns.tolist() == [6.0, 22.0, 38.0]


def test_round_trip_keeps_arrays_and_attrs(tmp_path):
    t = make_traj()
    path = save(t, tmp_path / "d.hdf5")
    back = load(path)
    for key in ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations"):
        np.testing.assert_array_equal(getattr(back, key), getattr(t, key))
        assert getattr(back, key).dtype == getattr(t, key).dtype
    assert back.env_id == "Hopper-v5" and back.level == "random"
    assert back.attrs["seed"] == 3
    assert back.attrs["package_versions"] == {"numpy": "x"}
    assert back.attrs["format_version"] == 1
    with h5py.File(path) as f:
        assert f.attrs["ref_max_score"] == 3234.3
        assert f["episode_starts"][()].tolist() == [0, 5, 10]


def test_summary_normalizes_with_d4rl_refs(tmp_path):
    s = summary(make_traj())
    assert s["episodes"] == 3 and s["transitions"] == 15
    assert s["return_mean"] == pytest.approx(np.mean([10, 35, 60]))
    expected = 100 * (s["return_mean"] + 20.272305) / (3234.3 + 20.272305)
    assert s["normalized_return_mean"] == pytest.approx(expected)
    assert s["terminals"] == 2 and s["timeouts"] == 1


def _rewrite(path, key, value):
    with h5py.File(path, "r+") as f:
        del f[key]
        if value is not None:
            f[key] = value


@pytest.mark.parametrize(
    "key,value,message",
    [
        ("rewards", None, "lacks the 'rewards' array"),
        ("rewards", np.zeros(14, np.float32), "unequal lengths"),
        ("rewards", np.full(15, np.nan, np.float32), "NaN or inf"),
        ("observations", np.full((15, 11), np.inf, np.float32), "NaN or inf"),
        ("observations", np.zeros((15, 17), np.float32), "obs dim 17.*Hopper-v5 expects 11"),
        ("actions", np.zeros((15, 6), np.float32), "action dim 6.*expects 3"),
        ("rewards", np.zeros(15, np.float64), "dtype float64"),
        ("episode_starts", np.array([0, 4, 10]), "disagree with the episode flags"),
    ],
)
def test_load_rejects_bad_files(tmp_path, key, value, message):
    path = save(make_traj(), tmp_path / "d.hdf5")
    _rewrite(path, key, value)
    with pytest.raises(UserError, match=message):
        load(path)


def test_load_rejects_flags_that_break_episodes(tmp_path):
    t = make_traj()
    t.timeouts[-1] = False
    with pytest.raises(UserError, match="neither a terminal nor a timeout"):
        save(t, tmp_path / "d.hdf5")
    t = make_traj()
    t.timeouts[4] = True
    with pytest.raises(UserError, match="both a terminal and a timeout"):
        save(t, tmp_path / "d.hdf5")
    assert not (tmp_path / "d.hdf5").exists()


def test_load_rejects_non_dtbench_files(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load(tmp_path / "missing.hdf5")
    (tmp_path / "text.hdf5").write_text("not hdf5")
    with pytest.raises(UserError, match="not an HDF5 file"):
        load(tmp_path / "text.hdf5")
    with h5py.File(tmp_path / "d4rl.hdf5", "w") as f:
        f["observations"] = np.zeros((3, 11))
        f["terminals"] = np.zeros(3)
    with pytest.raises(UserError, match="D4RL's layout: run `dtbench import`"):
        load(tmp_path / "d4rl.hdf5")


def test_failed_save_keeps_the_old_file(tmp_path):
    path = save(make_traj(seed=1), tmp_path / "d.hdf5")
    before = path.read_bytes()
    bad = make_traj()
    bad.rewards[3] = np.nan
    with pytest.raises(UserError):
        save(bad, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.hdf5"]


def test_compact_next_observations_round_trip(tmp_path):
    """`compact` stores one final observation per episode instead of next_observations
    (the rest is the next row's observation) and load rebuilds the same array."""
    from dtbench.behavior.levels import build_dataset
    from dtbench.envs import get_env

    t = build_dataset(get_env("hopper"), "random", 600, seed=0, num_envs=3)
    full = save(t, tmp_path / "full.hdf5", compress=True)
    small = save(t, tmp_path / "small.hdf5", compress=True, compact=True)
    with h5py.File(small) as f:
        assert "next_observations" not in f and f["final_observations"].shape == (
            t.num_episodes,
            11,
        )
    back = load(small)
    np.testing.assert_array_equal(back.next_observations, t.next_observations)
    assert small.stat().st_size < 0.75 * full.stat().st_size
