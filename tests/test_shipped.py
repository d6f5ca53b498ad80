"""The shipped behaviour policies (datasets/policies/ENV/): complete, within the issue's bands,
and what their cards say they are."""

import json

import numpy as np
import pytest

from dtbench.behavior.levels import build_dataset
from dtbench.behavior.policy import load_actor
from dtbench.behavior.shipped import medium_range, policies_root
from dtbench.data.format import load
from dtbench.envs import get_env

ROOT = policies_root()
SHIPPED = sorted(p.name for p in ROOT.glob("*") if (p / "card.json").is_file())
EXPERT_MIN = {"hopper": 70.0, "walker2d": 70.0, "halfcheetah": 55.0}  # D4RL-normalized
MEDIUM_BAND = (25.0, 60.0)


def test_hopper_policies_are_shipped():
    assert "hopper" in SHIPPED  # the README's main job (the quickstart study) needs them


@pytest.mark.parametrize("name", SHIPPED)
def test_card_files_and_bands(name):
    env = get_env(name)
    card = json.loads((ROOT / name / "card.json").read_text())
    assert card["env_id"] == env.env_id and "dtbench behavior train" in card["retrain"]
    expert, medium = card["expert"], card["medium"]
    assert expert["normalized"] >= EXPERT_MIN[name]
    assert MEDIUM_BAND[0] <= medium["normalized"] <= MEDIUM_BAND[1]
    assert medium["step"] < expert["step"] <= card["learner_steps_total"]
    lo, hi = medium_range(env, expert["return_mean"])  # the selection rule held
    assert lo <= medium["return_mean"] <= hi
    for which in ("expert", "medium"):
        c = card[which]
        assert c["normalized"] == pytest.approx(float(env.normalize(c["return_mean"])))
        actor = load_actor(ROOT / name / f"{which}.safetensors")
        assert actor.mu.out_features == env.act_dim
    replay = load(ROOT / name / "replay.hdf5")
    assert replay.num_transitions == medium["step"] == card["replay"]["transitions"]
    assert replay.env_id == env.env_id


@pytest.mark.parametrize("name", SHIPPED)
def test_every_learned_level_collects_from_a_fresh_checkout(name, tmp_path, monkeypatch):
    monkeypatch.setenv("DTBENCH_HOME", str(tmp_path))  # no learner directory: shipped files only
    env = get_env(name)
    for level in ("medium", "expert", "medium-expert", "medium-replay"):
        t = build_dataset(env, level, 1200, seed=0, num_envs=4)
        assert t.num_transitions == 1200 and t.level == level
        assert np.isfinite(t.observations).all()
        assert t.attrs["measured_expert_return"] > 0
