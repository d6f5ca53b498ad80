import json

import numpy as np
import pytest

from dtbench.behavior.levels import build_dataset
from dtbench.data.format import load
from dtbench.envs import get_env
from dtbench.errors import UserError


def test_same_seed_same_arrays_other_seed_differs():
    hopper = get_env("hopper")
    a = build_dataset(hopper, "random", 700, seed=5, num_envs=3)
    b = build_dataset(hopper, "random", 700, seed=5, num_envs=3)
    c = build_dataset(hopper, "random", 700, seed=6, num_envs=3)
    for key in ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    assert not np.array_equal(a.actions, c.actions)


def test_exact_count_and_consistent_transitions(hopper_random):
    t = load(hopper_random)
    assert t.num_transitions == 3000
    assert t.attrs["behavior_policy"] == "uniform-random" and t.attrs["seed"] == 0
    assert np.abs(t.actions).max() <= 1.0
    # within an episode, the next observation is the following row's observation
    inner = np.ones(t.num_transitions, bool)
    inner[t.episode_starts + t.episode_lengths - 1] = False
    np.testing.assert_array_equal(t.next_observations[inner], t.observations[1:][inner[:-1]])
    # hopper under random actions falls: every episode but the budget-cut last one terminates
    assert t.terminals[t.episode_starts[:-1] + t.episode_lengths[:-1] - 1].all()
    assert t.attrs["behavior_return_mean"] == pytest.approx(t.episode_returns.mean())


def test_time_limit_is_a_timeout_not_a_terminal():
    t = build_dataset(get_env("halfcheetah"), "random", 2000, seed=0, num_envs=2)
    assert t.episode_lengths.tolist() == [1000, 1000]
    assert not t.terminals.any()
    assert t.timeouts.sum() == 2


def test_unavailable_and_bad_levels_are_user_errors():
    with pytest.raises(UserError, match="unknown level"):
        build_dataset(get_env("hopper"), "mediocre", 10)
    with pytest.raises(UserError, match="positive"):
        build_dataset(get_env("hopper"), "random", 0)


def test_cli_collect_and_inspect(cli, tmp_path):
    out = tmp_path / "r.hdf5"
    r = cli("collect", "hopper", "random", "--transitions", 500, "--seed", 1, "--out", out)
    assert r.code == 0, r.err
    r = cli("inspect", out, "--json")
    assert r.code == 0
    s = json.loads(r.out)
    for key in (
        "env_id",
        "level",
        "transitions",
        "episodes",
        "return_mean",
        "return_min",
        "return_max",
        "normalized_return_mean",
        "ref_min",
        "ref_max",
        "provenance",
    ):
        assert key in s
    assert s["env_id"] == "Hopper-v5" and s["transitions"] == 500
    assert s["provenance"]["seed"] == 1
    assert "collect hopper random" in s["provenance"]["command_line"]
    r = cli("inspect", out)
    assert r.code == 0 and "Hopper-v5" in r.out


def test_cli_default_out_path(cli, tmp_path):
    r = cli("collect", "walker2d", "random", "-n", 50)
    assert r.code == 0, r.err
    assert (tmp_path / "home" / "datasets" / "walker2d-random-v5.hdf5").exists()


@pytest.mark.parametrize(
    "args,message",
    [
        (["collect", "ant", "random"], "unknown env 'ant'"),
        (["collect", "hopper", "mediocre"], "unknown level 'mediocre'"),
        (["collect", "hopper", "random", "-n", "0"], "must be positive"),
        (["collect", "hopper", "random", "-n", "-5"], "must be positive"),
        (["inspect", "/nonexistent/x.hdf5"], "does not exist"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(cli, args, message):
    r = cli(*args)
    assert r.code == 2
    assert message in r.err
    assert "Traceback" not in r.err
    assert len(r.err.strip().splitlines()) == 1


def test_cli_existing_out_needs_force(cli, hopper_random, tmp_path):
    out = tmp_path / "d.hdf5"
    out.write_bytes(hopper_random.read_bytes())
    before = out.read_bytes()
    r = cli("collect", "hopper", "random", "-n", 100, "--out", out)
    assert r.code == 2 and "--force" in r.err
    assert out.read_bytes() == before
    assert cli("collect", "hopper", "random", "-n", 100, "--out", out, "--force").code == 0
    assert load(out).num_transitions == 100
