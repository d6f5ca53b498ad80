import csv
import json
import time

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from dtbench.data.format import Trajectories, save
from dtbench.errors import UserError
from dtbench.evaluate.policy import load_policy
from dtbench.train.config import TrainConfig, parse_overrides, resolve_config
from dtbench.train.rundir import read_metrics, read_run, training_seconds
from dtbench.train.trainer import resume_run, start_run


def tiny_config(model="dt", **kw):
    base = {"steps": 20, "checkpoint_every": 5, "log_every": 5, "bf16": "off", "dropout": 0.1}
    return resolve_config("smoke", model, 11, 3, {**base, **kw})


def weights(run):
    return load_file(run / "model.safetensors")


def crash_at(n):
    """An on_step hook that kills training after step n, as a stop would."""

    def hook(step):
        if step == n:
            raise KeyboardInterrupt

    return hook


def train_to_end(dataset, cfg, run, **kw):
    tr, _ = start_run(dataset, cfg, run, **kw)
    tr.finish(tr.train())
    return tr


@pytest.mark.parametrize("model", ["dt", "ddt", "bc", "rvs", "edt"])
def test_interrupted_and_resumed_run_ends_with_identical_weights(tmp_path, hopper_random, model):
    cfg = tiny_config(model)
    train_to_end(hopper_random, cfg, tmp_path / "a")

    tr, _ = start_run(hopper_random, cfg, tmp_path / "b")

    with pytest.raises(KeyboardInterrupt):
        tr.train(on_step=crash_at(13))
    tr, _ = resume_run(tmp_path / "b")
    assert tr.step == 10  # the last checkpoint
    tr.finish(tr.train())
    wa, wb = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    steps = [
        int(r["step"])
        for r in csv.DictReader((tmp_path / "b" / "metrics.csv").read_text().splitlines())
    ]
    assert steps == [5, 10, 15, 20]


def test_resumed_run_counts_training_time_over_all_sessions(tmp_path, hopper_random):
    cfg = tiny_config()
    crash = crash_at(13)

    def slow_then_crash(step):  # 20 ms a step, so that each row spans ~0.1 s
        time.sleep(0.02)
        crash(step)

    tr, _ = start_run(hopper_random, cfg, tmp_path / "b")
    with pytest.raises(KeyboardInterrupt):
        tr.train(on_step=slow_then_crash)
    before = read_metrics(tmp_path / "b")
    tr, _ = resume_run(tmp_path / "b")
    tr.finish(tr.train(on_step=lambda step: time.sleep(0.02)))
    rows = read_metrics(tmp_path / "b")
    kept = training_seconds([r for r in before if r["step"] <= 10])
    assert tr.elapsed_before == pytest.approx(kept) and kept > 0.15
    elapsed = [r["elapsed_s"] for r in rows]
    assert [r["step"] for r in rows] == [5, 10, 15, 20]
    assert elapsed[2] > elapsed[1] + 0.05  # counts on from the first session, no restart
    total = training_seconds(rows)
    assert total == pytest.approx(elapsed[-1], abs=0.02) and total > 0.35
    assert read_run(tmp_path / "b")["training_s"] == pytest.approx(total, abs=0.1)


def test_training_seconds_sums_the_logged_intervals():
    rows = [
        {"step": 100, "steps_per_s": 5.0},
        {"step": 200, "steps_per_s": 10.0},
        {"step": 300, "steps_per_s": 4.0},  # a resumed session whose elapsed_s restarted
    ]
    assert training_seconds(rows) == pytest.approx(20 + 10 + 25)
    assert training_seconds([]) == 0.0


def test_seeded_runs_are_deterministic(tmp_path, hopper_random):
    train_to_end(hopper_random, tiny_config(seed=1), tmp_path / "a")
    train_to_end(hopper_random, tiny_config(seed=1), tmp_path / "b")
    train_to_end(hopper_random, tiny_config(seed=2), tmp_path / "c")
    wa, wb, wc = (weights(tmp_path / x) for x in "abc")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)


def test_run_directory_holds_everything(tmp_path, hopper_random):
    cfg = tiny_config("ddt", context=3, residual="gated", timestep_embedding="sinusoidal")
    run = tmp_path / "run"
    train_to_end(hopper_random, cfg, run)
    meta = read_run(run)
    assert TrainConfig.from_dict(meta["config"]) == cfg  # config round trip
    assert json.loads(json.dumps(cfg.to_dict())) == meta["config"]
    assert meta["status"] == "finished" and meta["steps_done"] == 20
    assert meta["dataset"]["fingerprint"].startswith("content:")
    assert len(meta["state_mean"]) == 11 and meta["rtg_scale"] == 1000.0
    assert "torch" in meta["package_versions"]
    rows = list(csv.DictReader((run / "metrics.csv").read_text().splitlines()))
    assert list(rows[0]) == ["step", "loss", "lr", "steps_per_s", "elapsed_s"]
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    assert ckpt["step"] == 20
    policy = load_policy(run)
    assert policy.checkpoint == "final" and policy.config == cfg
    np.testing.assert_allclose(policy.state_mean, meta["state_mean"])


def deterministic_dataset(path):
    """Two 40-step episodes whose action is a fixed function of the state."""
    rng = np.random.default_rng(0)
    n = 80
    obs = rng.normal(size=(n, 11)).astype(np.float32)
    act = np.tanh(obs[:, :3] * 0.8 - obs[:, 3:6] * 0.5).astype(np.float32)
    timeouts = np.zeros(n, bool)
    timeouts[[39, 79]] = True
    t = Trajectories(
        obs,
        act,
        rng.uniform(size=n).astype(np.float32),
        np.zeros(n, bool),
        timeouts,
        env_id="Hopper-v5",
        level="random",
    )
    return save(t, path)


@pytest.mark.parametrize("model", ["dt", "ddt", "bc"])
def test_each_model_overfits_a_tiny_deterministic_dataset(tmp_path, model):
    data = deterministic_dataset(tmp_path / "d.hdf5")
    cfg = resolve_config(
        "smoke",
        model,
        11,
        3,
        {
            "steps": 400,
            "lr": 3e-3,
            "warmup_steps": 20,
            "dropout": 0.0,
            "batch_size": 32,
            "context": 4,
            "d_model": 64,
            "n_layer": 2,
            "log_every": 50,
            "checkpoint_every": 400,
            "bf16": "off",
        },
    )
    tr = train_to_end(data, cfg, tmp_path / "run")
    assert tr.meta["final_loss"] < 0.01  # initial loss is about 0.3


def test_overrides_and_presets():
    assert parse_overrides(["lr=0.001", "model.n_layer=2", "residual=gated"]) == {
        "lr": 0.001,
        "n_layer": 2,
        "residual": "gated",
    }
    cfg = resolve_config("paper", "dt", 11, 3, {})
    assert (cfg.steps, cfg.batch_size, cfg.lr, cfg.warmup_steps, cfg.grad_clip) == (
        100_000,
        64,
        1e-4,
        10_000,
        0.25,
    )
    assert (cfg.model.context, cfg.model.n_layer, cfg.model.d_model, cfg.model.dropout) == (
        20,
        3,
        128,
        0.1,
    )


def test_train_cli_every_model_and_flag(cli, tmp_path, hopper_random):
    combos = [
        ["--model", "dt"],
        ["--model", "ddt", "--context", "1"],
        ["--model", "bc", "--top-percent", "10"],
        ["--model", "dt", "--timestep-embedding", "sinusoidal", "--residual", "gated"],
        [
            "--model",
            "ddt",
            "--residual",
            "gated",
            "--layers",
            "2",
            "--heads",
            "2",
            "--width",
            "16",
            "--dropout",
            "0.0",
            "--set",
            "head_layers=3",
        ],
        ["--model", "bc", "--no-bf16", "--device", "cpu", "--set", "adaln_init=random"],
    ]
    for i, flags in enumerate(combos):
        run = tmp_path / f"run{i}"
        r = cli("train", hopper_random, "--preset", "smoke", "--steps", "6", "--out", run, *flags)
        assert r.code == 0, (flags, r.err)
        assert (run / "model.safetensors").exists()
    cfg = read_run(tmp_path / "run4")["config"]
    assert cfg["model"]["n_head"] == 2 and cfg["model"]["head_layers"] == 3
    assert read_run(tmp_path / "run2")["config"]["top_percent"] == 10


def test_train_cli_resume_and_errors(cli, tmp_path, hopper_random):
    run = tmp_path / "run"
    assert cli("train", hopper_random, "--preset", "smoke", "--out", run).code == 0
    r = cli("train", hopper_random, "--preset", "smoke", "--out", run)
    assert r.code == 2 and "--resume" in r.err
    r = cli("train", "--resume", run)  # already finished: nothing to do, still exit 0
    assert r.code == 0, r.err
    bad = [
        (["train", hopper_random, "--model", "gpt", "--out", tmp_path / "x"], "unknown model"),
        (["train", hopper_random, "--preset", "huge", "--out", tmp_path / "x"], "unknown preset"),
        (["train", hopper_random, "--set", "lr", "--out", tmp_path / "x"], "key=value"),
        (["train", hopper_random, "--set", "foo=1", "--out", tmp_path / "x"], "unknown key"),
        (["train", hopper_random, "--context", "0", "--out", tmp_path / "x"], "context"),
        (["train", "--resume", tmp_path / "nope"], "does not exist"),
        (["train", "--resume", tmp_path], "not a dtbench run"),
        (["train", tmp_path / "missing.hdf5"], "does not exist"),
        (["train"], "DATASET"),
    ]
    for args, message in bad:
        r = cli(*args)
        assert r.code == 2 and message in r.err, (args, r.err)
        assert "Traceback" not in r.err


def test_resume_refuses_a_different_dataset(tmp_path, hopper_random):
    cfg = tiny_config()
    train_to_end(hopper_random, cfg, tmp_path / "run")
    other = deterministic_dataset(tmp_path / "other.hdf5")
    from dtbench.errors import UserError

    with pytest.raises(UserError, match="fingerprint differs"):
        resume_run(tmp_path / "run", other)


def test_the_same_data_collected_again_is_the_same_dataset(tmp_path):
    """A dataset's fingerprint is its content: collected again (another time in its
    attributes, another file hash) it is the same dataset, so a run resumes on it and a
    report keeps its runs in one group; one changed reward is another dataset. A run that
    recorded a file hash (before content fingerprints) is still checked by it."""
    import dataclasses

    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import load
    from dtbench.envs import get_env
    from dtbench.fsutil import file_sha256
    from dtbench.train.rundir import content_fingerprint, file_fingerprint, same_dataset

    env = get_env("hopper")
    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    save(build_dataset(env, "random", 400, seed=3), a)
    t = build_dataset(env, "random", 400, seed=3)
    t.attrs["collected_at"] = "another day"
    save(t, b, compress=True)
    assert file_sha256(a) != file_sha256(b)
    assert content_fingerprint(load(a)) == content_fingerprint(load(b))
    train_to_end(a, tiny_config(steps=10), tmp_path / "run")
    assert resume_run(tmp_path / "run", b, {"steps": 20}) is not None  # resumes on the copy
    changed = load(a)
    rewards = changed.rewards.copy()
    rewards[7] += 1e-3
    c = save(dataclasses.replace(changed, rewards=rewards), tmp_path / "c.hdf5")
    assert content_fingerprint(load(c)) != content_fingerprint(load(a))
    with pytest.raises(UserError, match="fingerprint differs"):
        resume_run(tmp_path / "run", c)
    assert same_dataset(file_fingerprint(a), a, load(a))  # a run recorded before
    assert not same_dataset(file_fingerprint(a), b, load(b))


def test_in_training_evaluation_logs_and_keeps_resume_exact(tmp_path, hopper_random):
    cfg = tiny_config("ddt", eval_every=10, eval_episodes=1)
    train_to_end(hopper_random, cfg, tmp_path / "a")
    tr, _ = start_run(hopper_random, cfg, tmp_path / "b")

    with pytest.raises(KeyboardInterrupt):
        tr.train(on_step=crash_at(13))
    tr, _ = resume_run(tmp_path / "b")
    tr.finish(tr.train())
    wa, wb = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    rows = list(csv.DictReader((tmp_path / "b" / "evals.csv").read_text().splitlines()))
    assert [(int(r["step"]), float(r["target"])) for r in rows] == [
        (10, 3600.0),
        (10, 1800.0),
        (20, 3600.0),
        (20, 1800.0),
    ]
    a_rows = (tmp_path / "a" / "evals.csv").read_text()
    assert a_rows == (tmp_path / "b" / "evals.csv").read_text()


def test_train_from_a_toml_file_and_from_a_runs_json(cli, hopper_random, tmp_path):
    """`--config run.toml` takes every training flag as a key; `--config RUN/run.json`
    re-launches that run's resolved config; flags on the command line win."""
    toml = tmp_path / "run.toml"
    toml.write_text(
        f'dataset = "{hopper_random}"\nmodel = "bc"\npreset = "smoke"\nsteps = 4\n'
        f'width = 16\nout = "{tmp_path / "a"}"\n[set]\nlr = 0.002\n'
    )
    r = cli("train", "--config", toml, "--seed", 3)
    assert r.code == 0, r.err
    a = json.loads((tmp_path / "a" / "run.json").read_text())["config"]
    assert (a["model"]["model"], a["model"]["d_model"], a["lr"], a["steps"]) == ("bc", 16, 2e-3, 4)
    assert a["seed"] == 3
    r = cli("train", "--config", tmp_path / "a" / "run.json", "--seed", 4, "--out", tmp_path / "b")
    assert r.code == 0, r.err
    b = json.loads((tmp_path / "b" / "run.json").read_text())["config"]
    assert {**b, "seed": 3} == a
    bad = tmp_path / "bad.toml"
    bad.write_text('modle = "dt"\n')
    r = cli("train", "--config", bad)
    assert r.code == 2 and "modle" in r.err


def test_tensorboard_logs_the_metrics(cli, hopper_random, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = tmp_path / "tb"
    run = tmp_path / "run"
    r = cli("train", hopper_random, "--preset", "smoke", "--out", run, "--tensorboard", tb)
    assert r.code == 0, r.err
    ev = EventAccumulator(str(tb))
    ev.Reload()
    loss = [e.value for e in ev.Scalars("train/loss")]
    logged = [float(x.split(",")[1]) for x in (run / "metrics.csv").read_text().split()[1:]]
    assert [e.step for e in ev.Scalars("train/loss")] == list(range(5, 31, 5))
    np.testing.assert_allclose(loss, logged, rtol=1e-5)


def test_exposure_matching_raises_the_batch(hopper_random, tmp_path, monkeypatch):
    from dtbench.data.sampler import SegmentSampler

    cfg = resolve_config("smoke", "dt", 11, 3, {"context": 1, "match_targets": 5, "steps": 2})
    assert cfg.effective_batch == 16 * 5
    sizes = []
    real = SegmentSampler.sample
    monkeypatch.setattr(SegmentSampler, "sample", lambda self, n: sizes.append(n) or real(self, n))
    tr, _ = start_run(hopper_random, cfg, tmp_path / "run")
    tr.finish(tr.train())
    assert sizes == [80, 80]
    # above the reference K the batch shrinks: K=40 against 20 trains on half the segments
    longer = {"context": 40, "match_targets": 20}
    assert resolve_config("cpu", "dt", 11, 3, longer).effective_batch == 32
    with pytest.raises(UserError, match="match_targets"):
        resolve_config("smoke", "dt", 11, 3, {"context": 10, "match_targets": -5})


def test_rtg_clip_bounds_come_from_the_training_data(hopper_random, tmp_path):
    cfg = resolve_config("smoke", "ddt", 11, 3, {"rtg_clip": "data", "steps": 2})
    tr, data = start_run(hopper_random, cfg, tmp_path / "run")
    tr.finish(tr.train())
    lo, hi = load_policy(tmp_path / "run").model.rtg_bounds.tolist()
    assert hi == pytest.approx(data.episode_returns.max() / 1000.0, rel=1e-5)
    assert lo <= 0.01


@pytest.mark.parametrize(
    "flags, fast",
    [
        ({"avx2", "fma"}, False),  # AVX2 EPYC: bf16 emulated, slower than fp32
        ({"avx512f", "avx512bw"}, False),  # AVX-512 without bf16 dot products
        ({"avx512f", "avx512_bf16"}, True),  # AVX-512 BF16 EPYC (Zen 4)
        ({"avx512f", "avx512_bf16", "amx_bf16", "amx_tile"}, True),  # AMX Xeon
    ],
)
def test_bf16_auto_is_on_where_the_cpu_has_bf16_in_hardware(monkeypatch, flags, fast):
    import torch

    from dtbench import device

    monkeypatch.setattr(device, "_cpu_flags", lambda: flags)
    device.cpu_has_fast_bf16.cache_clear()
    try:
        assert device.use_bf16("auto", torch.device("cpu")) is fast
        assert device.use_bf16("off", torch.device("cpu")) is False
        assert device.use_bf16("on", torch.device("cpu")) is True
    finally:
        device.cpu_has_fast_bf16.cache_clear()


def test_a_run_records_its_precision_and_machine_and_a_resume_that_changes_it(
    cli, tmp_path, hopper_random
):
    """bf16 = "auto" trains in bf16 autocast only with bf16 in hardware: a run resumed on
    another kind of machine goes on at another precision, which run.json records and the CLI
    says (dtbench.study.consistency refuses it inside a study)."""
    run = tmp_path / "run"
    tr, _ = start_run(hopper_random, tiny_config(bf16="auto"), run)
    with pytest.raises(KeyboardInterrupt):
        tr.train(on_step=crash_at(13))
    meta = read_run(run)
    here = "bf16 autocast" if tr.bf16 else "fp32"
    assert meta["precision"] == here and meta["machine"]["cpu"]
    assert isinstance(meta["machine"]["amx"], bool)
    other = "fp32" if here != "fp32" else "bf16 autocast"
    (run / "run.json").write_text(json.dumps({**meta, "precision": other}))  # made elsewhere
    r = cli("train", "--resume", run)
    assert r.code == 0, r.err
    assert f"trained in {other} and goes on in {here}" in r.err
    meta = read_run(run)
    assert meta["precision"] == other
    assert [(c["at_step"], c["precision"]) for c in meta["precision_changes"]] == [(10, here)]
    # a resume at the run's own precision records nothing
    tr, _ = start_run(hopper_random, tiny_config(bf16="auto"), tmp_path / "b")
    with pytest.raises(KeyboardInterrupt):
        tr.train(on_step=crash_at(13))
    r = cli("train", "--resume", tmp_path / "b")
    assert r.code == 0 and "goes on in" not in r.err
    assert "precision_changes" not in read_run(tmp_path / "b")


def test_a_bf16_run_records_its_kernels_and_a_resume_onto_emulated_ones(
    tmp_path, hopper_random, monkeypatch
):
    """A bf16 run records whether its matmuls ran on bf16 hardware ("native") or emulated
    (dtbench.device.bf16_kernels); one begun on native kernels and resumed where they are
    emulated records the change at the step it happened, as a precision change does."""
    from dtbench import device

    monkeypatch.setattr(device, "cpu_has_fast_bf16", lambda: True)
    run = tmp_path / "run"
    tr, _ = start_run(hopper_random, tiny_config(bf16="on"), run)
    assert read_run(run)["bf16_kernels"] == "native" and "bf16_override" not in read_run(run)
    with pytest.raises(KeyboardInterrupt):
        tr.train(on_step=crash_at(13))
    monkeypatch.setattr(device, "cpu_has_fast_bf16", lambda: False)
    tr, _ = resume_run(run)
    tr.finish(tr.train())
    meta = read_run(run)
    assert meta["precision"] == "bf16 autocast" and meta["bf16_kernels"] == "native"
    changes = [(c["at_step"], c["precision"], c["bf16_kernels"]) for c in meta["precision_changes"]]
    assert changes == [(10, "bf16 autocast", "emulated")]
    # an fp32 run records no kernels, and `bf16` overrides the config's setting
    fp32 = start_run(hopper_random, tiny_config(bf16="off"), tmp_path / "b")[0]
    assert not fp32.bf16 and "bf16_kernels" not in read_run(tmp_path / "b")
    on = start_run(hopper_random, tiny_config(bf16="off"), tmp_path / "c", bf16="on")[0]
    meta = read_run(tmp_path / "c")
    assert on.bf16 and meta["bf16_override"] == "on" and meta["config"]["bf16"] == "off"
    assert meta["bf16_kernels"] == "emulated"
