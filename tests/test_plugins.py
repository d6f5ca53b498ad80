"""Models from outside dtbench: `package.module:Name`, entry points, and the interface checks."""

import json
import sys
import textwrap

import pandas as pd
import pytest

from dtbench.models.config import MODEL_NAMES

PLUGIN = textwrap.dedent(
    """
    import torch
    from torch import nn

    class TinyMLP(nn.Module):
        uses_rtg = True

        def __init__(self, cfg):
            super().__init__()
            w = int(cfg.options.get("width", 16))
            self.net = nn.Sequential(
                nn.Linear(cfg.obs_dim + 1, w), nn.ReLU(), nn.Linear(w, cfg.act_dim), nn.Tanh()
            )

        def forward(self, states, actions, rtg, timesteps):
            return self.net(torch.cat([states, rtg], -1))

        def predict_last(self, states, actions, rtg, timesteps):
            return self.forward(states, actions, rtg, timesteps)[:, -1]

    class WrongShape(TinyMLP):
        def forward(self, states, actions, rtg, timesteps):
            return super().forward(states, actions, rtg, timesteps)[:, :, :1]

    class Peeks(TinyMLP):  # position t reads the mean of the whole segment: not causal
        def forward(self, states, actions, rtg, timesteps):
            s = states + states.mean(1, keepdim=True)
            return self.net(torch.cat([s, rtg], -1))

    class Memoryless(TinyMLP):  # each position reads its own step: no history, as it says
        reads_history = False

    class SaysNoHistory(Memoryless):  # but reads the running mean of the states before
        def forward(self, states, actions, rtg, timesteps):
            n = torch.arange(1, states.shape[1] + 1).view(1, -1, 1)
            return self.net(torch.cat([states.cumsum(1) / n, rtg], -1))

    class MakesNaN(TinyMLP):
        def forward(self, states, actions, rtg, timesteps):
            return super().forward(states, actions, rtg, timesteps) * float("nan")
    """
)


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    (tmp_path / "myplugin.py").write_text(PLUGIN)
    (tmp_path / "broken.py").write_text("raise RuntimeError('cannot even import')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "myplugin"
    for m in ("myplugin", "broken"):
        sys.modules.pop(m, None)


def train_and_sweep(cli, data, model, out, *opts, episodes=3):
    """A 4-step smoke run of `model` into `out`, swept; the sweep's CLI result."""
    r = cli("train", data, "--model", model, "--preset", "smoke", "--steps", 4, *opts, "--out", out)
    assert r.code == 0, r.err
    r = cli("sweep-rtg", out, "--targets", "0:120:5", "--episodes", episodes, "--max-steps", 5)
    assert r.code == 0, r.err
    return r


def test_a_module_model_trains_sweeps_and_reports_beside_dt(cli, plugin, hopper_random, tmp_path):
    runs = tmp_path / "runs"
    for model, opts in (("myplugin:TinyMLP", ["--set", 'options={"width": 8}']), ("dt", [])):
        train_and_sweep(cli, hopper_random, model, runs / model.replace(":", "-"), *opts)
    meta = json.loads((runs / "myplugin-TinyMLP" / "run.json").read_text())
    assert meta["model_source"] == {
        "name": "myplugin:TinyMLP",
        "target": "myplugin:TinyMLP",
        "source": "module",
        "package": "myplugin",
    }
    assert meta["config"]["model"]["options"] == {"width": 8}
    r = cli("report", runs, "--out", tmp_path / "rep", "--bootstrap", 20)
    assert r.code == 0, r.err
    labels = set(pd.read_csv(tmp_path / "rep" / "tables" / "scores.csv").label)
    assert labels == {'myplugin:TinyMLP K=5 (options={"width": 8})', "dt K=5"}


def test_a_model_that_reads_no_history_is_labelled_without_k(cli, plugin, hopper_random, tmp_path):
    """Its class says `reads_history = False`: run.json and the sweep record it, and the
    report names it without the K it is only fed (as the built-in rvs)."""
    runs = tmp_path / "runs"
    for model in ("myplugin:Memoryless", "rvs"):
        out = runs / model.replace(":", "-")
        r = train_and_sweep(cli, hopper_random, model, out, episodes=2)
        assert f"{model} on Hopper-v5" in r.out  # the sweep's title: no K
        sweep = json.loads((out / "sweep" / "sweep.json").read_text())
        assert json.loads((out / "run.json").read_text())["reads_history"] is False
        assert sweep["protocol"]["reads_history"] is False
    r = cli("report", runs, "--out", tmp_path / "rep", "--bootstrap", 20)
    assert r.code == 0, r.err
    labels = set(pd.read_csv(tmp_path / "rep" / "tables" / "scores.csv").label)
    assert labels == {"myplugin:Memoryless", "rvs"}


def test_a_run_whose_plugin_is_gone_names_the_package(
    cli, plugin, hopper_random, tmp_path, monkeypatch
):
    run = tmp_path / "run"
    r = cli(
        "train",
        hopper_random,
        "--model",
        "myplugin:TinyMLP",
        "--preset",
        "smoke",
        "--steps",
        2,
        "--out",
        run,
    )
    assert r.code == 0, r.err
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p != str(tmp_path)])
    sys.modules.pop("myplugin", None)
    r = cli("sweep-rtg", run, "--episodes", 1, "--max-steps", 5)
    assert r.code == 2 and "needs package myplugin" in r.err and "Traceback" not in r.err


@pytest.mark.parametrize(
    "name, words",
    [
        ("myplugin:TinyMLP", None),
        ("myplugin:WrongShape", "forward shapes"),
        ("myplugin:Peeks", "causal"),
        ("myplugin:Memoryless", None),
        ("myplugin:SaysNoHistory", "reads no history"),
        ("myplugin:MakesNaN", "forward shapes"),
        ("broken:Model", "cannot even import"),
        ("myplugin:Missing", "has no Missing"),
        ("nosuchmodel", "not an entry point"),
    ],
)
def test_check_model_names_the_failed_check(cli, plugin, name, words):
    r = cli("check-model", name)
    if words is None:
        assert r.code == 0 and "passes all 8 checks" in r.err, r.err
    else:
        assert r.code == 2 and words in r.err.strip().splitlines()[-1], r.err


def test_models_lists_the_builtins_and_entry_points(cli):
    r = cli("models", "--json")
    rows = json.loads(r.out)
    n = len(MODEL_NAMES)
    assert [x["name"] for x in rows[:n]] == ["dt", "ddt", "bc", "rvs", "edt"]
    assert all(x["source"] == "built-in" for x in rows[:n])
    assert all(x["source"] == "entry point" for x in rows[n:])


def test_an_unknown_model_in_train_and_study_is_one_line(cli, hopper_random, tmp_path):
    r = cli("train", hopper_random, "--model", "gpt9", "--out", tmp_path / "x")
    assert r.code == 2 and "unknown model 'gpt9'" in r.err
    assert not (tmp_path / "x").exists()
