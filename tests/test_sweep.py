import json

import numpy as np
import pandas as pd
import pytest

from dtbench.envs import get_env
from dtbench.errors import UserError
from dtbench.evaluate.sweep import run_sweep
from dtbench.evaluate.sweepdir import read_sweep, summarize, write_sweep
from dtbench.evaluate.targets import parse_targets

HOPPER = get_env("hopper")


def test_parse_targets():
    np.testing.assert_allclose(parse_targets("raw:3600, 1800", HOPPER, 0, 1), [3600, 1800])
    raw = parse_targets("0:100:3", HOPPER, 0, 1)
    np.testing.assert_allclose(
        raw, [HOPPER.ref_min, (HOPPER.ref_min + HOPPER.ref_max) / 2, HOPPER.ref_max]
    )
    default = parse_targets(None, HOPPER, 100.0, 1000.0)
    assert default[0] == 100.0 and 1200.0 in default
    assert {1000.0, 1800.0, 3600.0} <= set(default) and len(default) == 13
    for bad in ("0:1", "a,b", "0:1:0", "0:1:2.5", "raw:", "3600,1800"):
        with pytest.raises(UserError, match="--targets"):
            parse_targets(bad, HOPPER, 0, 1)


def test_summary_rows_are_exact():
    t = summarize(
        np.array([10.0, 20.0]),
        np.array([10.0, 10.0, 20.0, 20.0]),
        np.array([1.0, 3.0, 5.0, 5.0]),
        np.array([4, 6, 10, 10]),
        np.array([True, False, False, False]),
        HOPPER,
        50.0,
        25.0,
    )
    r0, r1 = t.iloc[0], t.iloc[1]
    assert (r0.return_mean, r0.return_std, r0.length_mean, r0.episodes) == (2.0, np.sqrt(2), 5.0, 2)
    assert r0.terminated_fraction == 0.5 and r0.oracle == 10.0 and r0.dataset_best == 50.0
    assert r0.return_ci_low >= 1.0 and r0.return_ci_high <= 3.0
    assert (r1.return_ci_low, r1.return_ci_high) == (5.0, 5.0)
    assert r1.normalized_mean == pytest.approx(HOPPER.normalize(5.0))


def test_sweep_round_trip_and_protocol(smoke_runs, tmp_path):
    s = run_sweep(smoke_runs["ddt"], "0:120:3", episodes=2, bf16="off", max_steps=30)
    assert len(s.table) == 3 and len(s.episodes) == 6
    assert s.episodes.groupby("target").seed.apply(list).tolist() == [[0, 1]] * 3
    p = s.protocol
    assert p["model"] == "ddt" and p["checkpoint"] == "final" and p["episodes_per_target"] == 2
    assert p["precision"] == "fp32" and p["ref_max"] == 3234.3
    out = write_sweep(s, tmp_path / "S")
    assert sorted(x.name for x in out.iterdir()) == [
        "episodes.csv",
        "sweep.csv",
        "sweep.json",
        "sweep.md",
    ]
    back = read_sweep(out)
    pd.testing.assert_frame_equal(back.table, s.table, check_dtype=False)
    assert back.protocol == json.loads(json.dumps(p))
    with pytest.raises(UserError, match="--force"):
        write_sweep(s, out)


def test_sweep_cli(cli, smoke_runs, tmp_path):
    out = tmp_path / "S"
    r = cli(
        "sweep-rtg",
        smoke_runs["dt"],
        "--episodes",
        2,
        "--targets",
        "0:120:6",
        "--out",
        out,
        "--max-steps",
        40,
    )
    assert r.code == 0, r.err
    table = pd.read_csv(out / "sweep.csv")
    assert len(table) == 6 and (table.episodes == 2).all()
    for col in (
        "target",
        "target_normalized",
        "return_mean",
        "return_std",
        "return_ci_low",
        "return_ci_high",
        "normalized_mean",
        "length_mean",
        "episodes",
        "oracle",
        "dataset_best",
        "dataset_mean",
    ):
        assert col in table
    assert "| target |" in (out / "sweep.md").read_text()
    bad = [
        (["sweep-rtg", tmp_path / "nope"], "does not exist"),
        (["sweep-rtg", tmp_path], "not a dtbench run"),
        (["sweep-rtg", smoke_runs["dt"], "--targets", "1:2", "--out", tmp_path / "x"], "range"),
        (["sweep-rtg", smoke_runs["dt"], "--episodes", 0, "--out", tmp_path / "x"], "episodes"),
        (["sweep-rtg", smoke_runs["dt"], "--out", out], "--force"),
    ]
    for args, message in bad:
        r = cli(*args)
        assert r.code == 2 and message in r.err, (args, r.err)


def test_sweep_rejects_a_run_for_an_unknown_env(smoke_runs, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(smoke_runs["bc"], run)
    meta = json.loads((run / "run.json").read_text())
    meta["dataset"]["env_id"] = "Ant-v5"
    (run / "run.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match="Ant-v5"):
        run_sweep(run, "100", episodes=1)


def test_kept_checkpoints_are_swept_as_cells_of_their_own(cli, hopper_random, tmp_path):
    """keep_checkpoints saves the weights at those steps; `sweep-rtg --checkpoint` sweeps
    them and the report shows each step as a cell (budget curves)."""
    run = tmp_path / "run"
    r = cli(
        "train",
        hopper_random,
        "--preset",
        "smoke",
        "--steps",
        12,
        "--out",
        run,
        "--set",
        "keep_checkpoints=[4, 8]",
    )
    assert r.code == 0, r.err
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "step_00000004.safetensors",
        "step_00000008.safetensors",
    ]
    for step in (4, 8, None):
        extra = [] if step is None else ["--checkpoint", step]
        r = cli("sweep-rtg", run, "--targets", "0:120:5", "--episodes", 3, "--max-steps", 5, *extra)
        assert r.code == 0, r.err
    p4 = json.loads((run / "sweep-step4" / "sweep.json").read_text())["protocol"]
    assert p4["checkpoint"] == "step 4" and p4["train_steps"] == 4
    r = cli("sweep-rtg", run, "--checkpoint", 5)
    assert r.code == 2 and "kept steps: 4, 8" in r.err
    r = cli(
        "report",
        run,
        tmp_path / "run" / "sweep-step4",
        tmp_path / "run" / "sweep-step8",
        "--out",
        tmp_path / "rep",
        "--bootstrap",
        20,
    )
    assert r.code == 0, r.err
    labels = pd.read_csv(tmp_path / "rep" / "tables" / "scores.csv").label.tolist()
    assert sorted(labels) == ["dt K=5", "dt K=5 (weights=step 4)", "dt K=5 (weights=step 8)"]


def test_an_edt_sweep_records_the_history_lengths_it_chose(hopper_random, tmp_path):
    from dtbench.train.config import resolve_config
    from dtbench.train.trainer import start_run

    cfg = resolve_config("smoke", "edt", 11, 3, {"steps": 4, "bf16": "off"})
    tr, _ = start_run(hopper_random, cfg, tmp_path / "run")
    tr.finish(tr.train())
    s = run_sweep(tmp_path / "run", "0:120:2", episodes=2, bf16="off", max_steps=12)
    h = s.episodes["history_mean"]
    assert ((h >= 1) & (h <= cfg.model.context)).all()
    assert s.protocol["history"].startswith("elastic")
