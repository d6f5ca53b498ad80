"""Bad input and damaged files: one line, exit 2, nothing on disk lost or half-written.

Each test here failed before its fix (the issue's defect number in the docstring)."""

from __future__ import annotations

import errno
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import textwrap
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from dtbench.errors import UserError


def one_line_error(r, *words: str) -> None:
    assert r.code == 2, (r.code, r.err)
    assert "Traceback" not in r.err, r.err
    lines = r.err.strip().splitlines()  # progress bars may come before the error
    assert lines[-1].startswith("error: ") and sum("error" in x for x in lines) == 1, r.err
    for w in words:
        assert w in lines[-1], (w, r.err)


def copy_run(run: Path, tmp_path: Path, name: str = "run") -> Path:
    dst = tmp_path / name
    shutil.copytree(run, dst)
    return dst


def edit_run_json(run: Path, **changes) -> None:
    meta = json.loads((run / "run.json").read_text())
    meta.update(changes)
    (run / "run.json").write_text(json.dumps(meta))


# -- 1. export to a relative directory, with a space in its path ---------------------------
def test_export_to_a_relative_out_dir(cli, hopper_random, tmp_path, monkeypatch):
    import minari

    monkeypatch.chdir(tmp_path)
    r = cli("export", hopper_random, "--format", "minari", "--out", "some/rel dir/ds")
    assert r.code == 0, r.err
    out = tmp_path / "some" / "rel dir" / "ds"
    assert (out / "data" / "main_data.hdf5").is_file()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "some" / "rel dir"))
    assert minari.load_dataset(str(out)).total_steps == 3000


# -- 2. and 3. damaged weights and checkpoints ------------------------------------------------
def test_damaged_safetensors_is_named(cli, smoke_runs, tmp_path):
    run = copy_run(smoke_runs["dt"], tmp_path)
    (run / "model.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}xxxxxx")
    one_line_error(cli("sweep-rtg", run, "--episodes", 1, "--max-steps", 5), "damaged")
    assert not (run / "sweep").exists()


@pytest.mark.filterwarnings("error")  # nothing but the one line: no torch warning before it
def test_a_pickled_object_checkpoint_is_refused_in_one_line(cli, smoke_runs, tmp_path):
    run = copy_run(smoke_runs["dt"], tmp_path)
    (run / "model.safetensors").unlink()
    edit_run_json(run, status="running")
    with open(run / "checkpoint.pt", "wb") as f:
        pickle.dump({"model": Namespace(evil=True), "step": 3}, f)
    before = (run / "run.json").read_bytes()
    one_line_error(cli("train", "--resume", run), "weights-only", "checkpoint.pt")
    assert (run / "run.json").read_bytes() == before
    one_line_error(cli("sweep-rtg", run, "--episodes", 1, "--max-steps", 5), "weights-only")


# -- 4. the atomic writer under SIGKILL and SIGTERM, killed in the middle of its write --------
WRITER = textwrap.dedent(
    """
    import signal, sys, time
    from pathlib import Path
    from dtbench.cli import _sigterm
    from dtbench.fsutil import atomic_path
    signal.signal(signal.SIGTERM, _sigterm)
    with atomic_path(Path(sys.argv[1])) as tmp, open(tmp, "w") as f:
        f.write("new, half written")
        f.flush()
        print("writing", flush=True)
        time.sleep(60)
        f.write(" and finished")
    """
)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_write_killed_midway_leaves_the_old_file(tmp_path, sig):
    out = tmp_path / "data.hdf5"
    out.write_text("old")
    p = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(out)], stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "writing"  # the temporary file holds bytes now
    assert any(q.name.startswith(".data.tmp-") for q in tmp_path.iterdir())
    p.send_signal(sig)
    p.wait(timeout=30)
    assert out.read_text() == "old"
    if sig == signal.SIGTERM:  # a catchable signal also removes the temporary file
        assert [q.name for q in tmp_path.iterdir()] == ["data.hdf5"]


# -- full disk, read-only location ------------------------------------------------------------
def test_a_full_disk_is_one_line_and_keeps_the_old_file(cli, tmp_path, monkeypatch):
    import h5py

    out = tmp_path / "d.hdf5"
    out.write_text("old")
    real = h5py.File

    def full(name, mode="r", *a, **kw):
        if mode == "w":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(name, mode, *a, **kw)

    monkeypatch.setattr("dtbench.data.format.h5py.File", full)
    r = cli("collect", "hopper", "random", "-n", 200, "--out", out, "--force")
    one_line_error(r, "No space left on device", str(out))
    assert out.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir() if q.name != "home"] == ["d.hdf5"]


def test_a_read_only_location_is_one_line(cli):
    # /sys refuses new entries even to root
    one_line_error(
        cli("collect", "hopper", "random", "-n", 200, "--out", "/sys/dtbench-test/d.hdf5"),
        "cannot write",
    )


def test_paths_with_spaces(cli, tmp_path):
    out = tmp_path / "a dir" / "my data.hdf5"
    assert cli("collect", "hopper", "random", "-n", 200, "--out", out).code == 0
    assert cli("inspect", out).code == 0


# -- 5. every default location comes from dtbench/paths.py ------------------------------------
def test_only_paths_module_knows_the_default_locations():
    root = Path(__file__).resolve().parents[1] / "dtbench"
    offenders = []
    for path in root.rglob("*.py"):
        if path.name == "paths.py":
            continue
        text = path.read_text()
        for needle in ("DTBENCH_HOME", '"datasets" / "policies"', ".dtbench", "parents[2]"):
            code = "\n".join(
                line for line in text.splitlines() if not line.lstrip().startswith(("#", '"'))
            )
            if needle in code and "help=" not in code.split(needle)[0].splitlines()[-1]:
                offenders.append(f"{path.relative_to(root)}: {needle}")
    assert offenders == []


def test_policies_root_prefers_the_installed_package_data(tmp_path, monkeypatch):
    from dtbench import paths

    monkeypatch.delenv("DTBENCH_POLICIES", raising=False)
    pkg = tmp_path / "dtbench"
    (pkg / "_data" / "policies").mkdir(parents=True)
    monkeypatch.setattr(paths, "_PACKAGE", pkg)
    assert paths.policies_root() == pkg / "_data" / "policies"
    shutil.rmtree(pkg / "_data")
    (tmp_path / "datasets" / "policies").mkdir(parents=True)
    assert paths.policies_root() == tmp_path / "datasets" / "policies"
    assert paths.policy_set_dir("v1") == tmp_path / "datasets" / "policies" / "v1"
    monkeypatch.setenv("DTBENCH_POLICIES", str(tmp_path / "mine"))
    assert paths.policy_set_dir("v1") == tmp_path / "mine"


# -- 6. bad values for seeds, devices, overrides ----------------------------------------------
@pytest.mark.parametrize(
    "args, words",
    [
        (("collect", "hopper", "random", "-n", 100, "--seed", -1), ["--seed", ">= 0"]),
        (("sweep-rtg", "RUN", "--seed", -1), ["--seed"]),
        (("sweep-rtg", "RUN", "--device", "gpu"), ["--device", "auto, cpu or cuda"]),
        (("train", "DATA", "--seed", -1, "--preset", "smoke"), ["seed"]),
        (("train", "DATA", "--set", "lr=abc", "--preset", "smoke"), ["lr", "abc"]),
        (("train", "DATA", "--set", "steps=1.5", "--preset", "smoke"), ["steps"]),
        (("behavior", "train", "hopper", "--seed", -1), ["--seed"]),
    ],
)
def test_bad_values_are_one_line_errors(cli, hopper_random, smoke_runs, tmp_path, args, words):
    sub = {"RUN": str(smoke_runs["dt"]), "DATA": str(hopper_random)}
    args = [sub.get(str(a), a) for a in args]
    one_line_error(cli(*args, *(["--out", tmp_path / "x"] if args[0] == "train" else [])), *words)
    assert not (tmp_path / "x").exists()


# -- 7. a refused run leaves no run directory; --device applies on resume ---------------------
def test_cuda_without_cuda_makes_no_run_dir(cli, hopper_random, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    run = tmp_path / "run"
    r = cli("train", hopper_random, "--preset", "smoke", "--device", "cuda", "--out", run)
    one_line_error(r, "CUDA")
    assert not run.exists()


def test_resume_may_change_device_and_threads(cli, smoke_runs, tmp_path):
    run = copy_run(smoke_runs["ddt"], tmp_path)
    (run / "model.safetensors").unlink()
    edit_run_json(run, status="running")
    cfg = json.loads((run / "run.json").read_text())["config"]
    cfg["device"] = "cuda"
    edit_run_json(run, config=cfg)
    r = cli("train", "--resume", run, "--device", "cpu", "--threads", 1)
    assert r.code == 0, r.err
    meta = json.loads((run / "run.json").read_text())
    assert meta["config"]["device"] == "cpu" and meta["config"]["threads"] == 1
    assert meta["status"] == "finished"


# -- 8. resuming a finished run: untouched, or extended by --steps; other flags refused -------
def test_resume_of_a_finished_run(cli, smoke_runs, tmp_path):
    run = copy_run(smoke_runs["dt"], tmp_path)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    r = cli("train", "--resume", run)
    assert r.code == 0 and "nothing to do" in r.err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    one_line_error(cli("train", "--resume", run, "--context", 3), "--context", "cannot change")
    one_line_error(cli("train", "--resume", run, "--model", "bc"), "--model")
    r = cli("train", "--resume", run, "--steps", 30)
    assert r.code == 0, r.err
    meta = json.loads((run / "run.json").read_text())
    assert meta["steps_done"] == 30 and meta["config"]["steps"] == 30
    assert meta["status"] == "finished" and np.isfinite(meta["final_loss"])
    steps = [int(line.split(",")[0]) for line in (run / "metrics.csv").read_text().split()[1:]]
    assert steps[-1] == 30 and steps == sorted(set(steps))
    assert (run / "model.safetensors").read_bytes() != before["model.safetensors"]


# -- 9. one unit for target specs ----------------------------------------------------------
def test_target_specs_are_normalized_unless_marked_raw():
    from dtbench.envs import get_env
    from dtbench.evaluate.targets import parse_targets

    env = get_env("hopper")
    span = env.ref_max - env.ref_min
    got = parse_targets("0:120:13", env, 0.0, 1.0)
    np.testing.assert_allclose(got, env.ref_min + np.linspace(0, 1.2, 13) * span)
    np.testing.assert_allclose(
        parse_targets("50,100", env, 0, 1), env.ref_min + np.array([0.5, 1]) * span
    )
    np.testing.assert_allclose(parse_targets("raw:3600,1800", env, 0, 1), [3600, 1800])
    np.testing.assert_allclose(parse_targets("raw:0:3000:4", env, 0, 1), [0, 1000, 2000, 3000])
    both = parse_targets("0:100:3+raw:3600,1800", env, 0, 1)
    np.testing.assert_allclose(
        both, sorted([*(env.ref_min + np.array([0, 0.5, 1]) * span), 1800, 3600])
    )
    # `paper`: each env's own DT-paper targets, so one spec serves a study over envs
    np.testing.assert_allclose(
        parse_targets("0:100:3+paper", env, 0, 1), parse_targets("0:100:3+raw:3600,1800", env, 0, 1)
    )
    cheetah = get_env("halfcheetah")
    np.testing.assert_allclose(parse_targets("paper", cheetah, 0, 1), [12000, 6000])
    with pytest.raises(UserError, match="give normalized scores"):
        parse_targets("raw:paper", env, 0, 1)
    with pytest.raises(UserError, match="give normalized scores"):
        parse_targets("papers", env, 0, 1)
    with pytest.raises(UserError, match="empty part"):
        parse_targets("0:100:3+", env, 0, 1)
    with pytest.raises(UserError, match="raw:0:3600:2"):
        parse_targets("0:3600:2", env, 0, 1)
    with pytest.raises(UserError, match="empty"):
        parse_targets("", env, 0, 1)
    with pytest.raises(UserError, match="far outside"):
        parse_targets("raw:50000", env, 0, 1)


def test_sweep_rtg_refuses_a_raw_range_and_an_empty_spec(cli, smoke_runs, tmp_path):
    run = smoke_runs["bc"]
    one_line_error(cli("sweep-rtg", run, "--targets", "0:3600:2", "--out", tmp_path / "s"), "raw:")
    one_line_error(cli("sweep-rtg", run, "--targets", "", "--out", tmp_path / "s"), "empty")
    assert not (tmp_path / "s").exists()


# -- 10. run names carry the variant -----------------------------------------------------------
def test_default_run_names_differ_by_variant(cli, hopper_random, tmp_path, monkeypatch):
    from dtbench.train.config import resolve_config
    from dtbench.train.launch import run_name

    plain = resolve_config("smoke", "bc", 11, 3, {})
    top = resolve_config("smoke", "bc", 11, 3, {"top_percent": 10.0})
    wide = resolve_config("smoke", "bc", 11, 3, {"d_model": 64, "n_layer": 2})
    names = {run_name(c, "hopper", "medium", "smoke") for c in (plain, top, wide)}
    assert len(names) == 3
    assert run_name(plain, "hopper", "medium", "smoke") == "hopper-medium__bc_K5__seed0"
    assert "top_percent-10" in run_name(top, "hopper", "medium", "smoke")
    monkeypatch.chdir(tmp_path)
    for extra in ([], ["--top-percent", 10]):
        r = cli("train", hopper_random, "--model", "bc", "--preset", "smoke", "--steps", 2, *extra)
        assert r.code == 0, r.err
    assert len(list((tmp_path / "runs").iterdir())) == 2


# -- 11. a damaged run.json is named on open ---------------------------------------------------
@pytest.mark.parametrize(
    "change, word",
    [
        ({"state_mean": [0.0] * 5}, "state_mean has 5 values"),
        ({"state_std": [0.0] * 11}, "state_std"),
        ({"rtg_scale": 0}, "rtg_scale"),
        ({"dataset": {"env_id": "Hopper-v5"}}, "dataset record lacks"),
    ],
)
def test_damaged_run_json_is_named(cli, smoke_runs, tmp_path, change, word):
    run = copy_run(smoke_runs["dt"], tmp_path)
    edit_run_json(run, **change)
    one_line_error(cli("sweep-rtg", run, "--episodes", 1, "--max-steps", 5), "damaged", word)


# -- 12. a study is checked whole before any work -----------------------------------------------
STUDY = """
name = "bad"
[grid]
envs = ["hopper"]
levels = ["random"]
models = ["dt"]
seeds = SEEDS
VARIANTS
[data]
transitions = 2000
[train]
preset = "smoke"
[sweep]
targets = "TARGETS"
episodes = 1
"""


@pytest.mark.parametrize(
    "seeds, targets, variants, word",
    [
        ("[-1]", "0:120:3", "", "seeds"),
        ("[0]", "a:b:c", "", "[sweep] targets"),
        ("[0]", "0:120:3", 'variants = [{lr = "fast"}]', "lr"),
        ("[0]", "0:120:3", "contexts = [20]\nvariants = [{context = 1}]", "context"),
    ],
)
def test_a_bad_study_fails_before_collecting(cli, tmp_path, seeds, targets, variants, word):
    path = tmp_path / "bad.toml"
    text = STUDY.replace("SEEDS", seeds).replace("TARGETS", targets)
    path.write_text(text.replace("VARIANTS", variants))
    out = tmp_path / "out"
    one_line_error(cli("study", path, "--out", out), str(path), word)
    assert not out.exists()


# -- CLI conventions -------------------------------------------------------------------------------
def test_version_and_short_help(cli):
    from dtbench import __version__

    r = cli("--version")
    assert r.code == 0 and r.out.strip() == f"dtbench {__version__}"
    r = cli("train", "-h")
    assert r.code == 0 and "--resume" in r.out


def test_long_error_lines_do_not_wrap_when_redirected(tmp_path):
    long = tmp_path / ("x" * 150) / "d.hdf5"
    p = subprocess.run(
        [sys.executable, "-m", "dtbench", "inspect", str(long)],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "80"},
    )
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and str(long) in p.stderr


def test_reading_runs_and_sweeps_does_not_load_torch():
    code = (
        "import sys, dtbench.report, dtbench.train.rundir, dtbench.evaluate.sweepdir, "
        "dtbench.study.spec; print('torch' in sys.modules)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"


# -- every other file dtbench reads: sweep directories, study state, policy cards ------------
def test_damaged_sweep_dirs_are_named(cli, smoke_runs, tmp_path):
    from dtbench.evaluate.sweep import run_sweep
    from dtbench.evaluate.sweepdir import write_sweep

    sweep = write_sweep(run_sweep(smoke_runs["bc"], "0:100:2", 1, max_steps=5), tmp_path / "S")
    doc = json.loads((sweep / "sweep.json").read_text())
    del doc["protocol"]["env_id"]
    (sweep / "sweep.json").write_text(json.dumps(doc))
    one_line_error(cli("report", sweep, "--out", tmp_path / "r"), "damaged sweep", "env_id")
    (sweep / "sweep.json").write_text("{")
    one_line_error(cli("report", sweep, "--out", tmp_path / "r"), "damaged sweep")
    assert not (tmp_path / "r").exists()


def test_damaged_study_state_and_policy_card_are_named(cli, tmp_path, monkeypatch):
    (tmp_path / "st").mkdir()
    (tmp_path / "st" / "study.json").write_text("{oops")
    one_line_error(cli("study", "smoke", "--out", tmp_path / "st", "--status"), "study.json")
    policies = tmp_path / "pol"
    shutil.copytree(
        Path(__file__).resolve().parents[1] / "datasets" / "policies" / "v1" / "hopper",
        policies / "hopper",
        ignore=shutil.ignore_patterns("replay.hdf5"),
    )
    (policies / "hopper" / "card.json").write_text("not json")
    monkeypatch.setenv("DTBENCH_POLICIES", str(policies))
    r = cli("collect", "hopper", "medium", "-n", 100, "--out", tmp_path / "m.hdf5")
    one_line_error(r, "card.json", "damaged")


def test_the_wheel_lists_every_package():
    """pyproject lists its packages (dtbench._data maps datasets/ into the wheel): a new
    subpackage left out of the list would be missing from a non-editable install."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    listed = set(
        tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {"dtbench"} | {
        f"dtbench.{p.parent.name}" for p in (root / "dtbench").glob("*/__init__.py")
    }
    assert listed == found | {"dtbench._data"}


def test_bench_collect_refuses_too_few_learner_steps_before_any_work(cli):
    one_line_error(
        cli("bench", "collect", "--learner-steps", 50, "--transitions", 8), "--learner-steps 50"
    )
