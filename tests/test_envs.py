import subprocess
import sys

import pytest

from dtbench.envs import ENVS, get_env
from dtbench.errors import UserError


@pytest.mark.parametrize(
    "name,env_id",
    [("hopper", "Hopper-v5"), ("HalfCheetah-v5", "HalfCheetah-v5"), ("WALKER2D", "Walker2d-v5")],
)
def test_names_and_ids_resolve(name, env_id):
    assert get_env(name).env_id == env_id


def test_unknown_env_names_the_known_ones():
    with pytest.raises(UserError, match="unknown env 'ant'.*hopper"):
        get_env("ant")


def test_registry_facts():
    hopper = get_env("hopper")
    assert (hopper.ref_min, hopper.ref_max) == (-20.272305, 3234.3)
    assert hopper.dt_targets == (3600.0, 1800.0)
    assert hopper.normalize(hopper.ref_max) == pytest.approx(100.0)
    assert hopper.normalize(hopper.ref_min) == pytest.approx(0.0)
    assert all(e.max_episode_steps == 1000 and e.rtg_scale == 1000.0 for e in ENVS.values())


def test_env_dims_match_gymnasium():
    from dtbench.envs import make_env

    for info in ENVS.values():
        env = make_env(info)
        assert env.observation_space.shape == (info.obs_dim,)
        assert env.action_space.shape == (info.act_dim,)
        assert env.spec.max_episode_steps == 1000
        env.close()


def test_halfcheetah_is_quiet_and_leaves_no_mujoco_log(tmp_path):
    code = (
        "from dtbench.envs import get_env, make_env, make_vector_env\n"
        "make_env(get_env('halfcheetah')).reset(seed=0)\n"
        "v = make_vector_env(get_env('halfcheetah'), 2, mode='async'); v.reset(seed=0); v.close()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "deprecated" not in r.stderr + r.stdout
    assert list(tmp_path.iterdir()) == []
