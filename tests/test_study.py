import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from dtbench.errors import UserError
from dtbench.study.runner import run_study
from dtbench.study.spec import load_study, shipped_studies

TINY = """
name = "tiny"
[grid]
envs = ["hopper"]
levels = ["random"]
models = ["dt", "ddt"]
seeds = [0]
{variants}
[data]
transitions = 2000
[train]
preset = "smoke"
steps = {steps}
set = {{ checkpoint_every = 20, log_every = 20 }}
[sweep]
targets = "0:120:3"
episodes = 2
max_steps = 30
[report]
bootstrap = 20
"""


# A study whose subject is not the worker pool runs with `--workers 1`: its cells run in this
# process, not in two spawned workers that each import torch, gymnasium and mujoco first
# (seconds each, most of a tiny study's time).


def tiny(tmp_path, steps=40, variants="", name="tiny.toml") -> Path:
    p = tmp_path / name
    p.write_text(TINY.format(steps=steps, variants=variants))
    return p


def sweeps(out: Path) -> dict[str, pd.DataFrame]:
    return {
        p.parent.parent.name: pd.read_csv(p) for p in sorted(out.glob("runs/*/sweep/sweep.csv"))
    }


def test_shipped_studies_load():
    names = set(shipped_studies())
    assert {"smoke", "quickstart", "seed-study-cpu", "paper"} <= names
    seed = load_study("seed-study-cpu")
    assert len(seed.cells) == 2 * 3 * 4 * 3
    kinds = {(c.model, c.context) for c in seed.cells}
    assert kinds == {("dt", 20), ("ddt", 20), ("bc", 20), ("dt", 1)}
    assert {c.env for c in seed.cells} == {"hopper", "halfcheetah"}


@pytest.mark.parametrize(
    "text,message",
    [
        ("[grid]\nenvs=['ant']\nlevels=['random']\nmodels=['dt']", "unknown env"),
        ("[grid]\nenvs=['hopper']\nlevels=['random']\nmodels=['gpt']", "unknown model"),
        ("[grid]\nenvs=['hopper']\nlevels=['random']\nmodels=['dt']\ncontexts=[0]", "contexts"),
        ("[grid]\nenvs=['hopper']\nlevels=['random']\nmodels=['dt']\nbogus=1", "unknown key"),
        ("[grid]\nenvs=['hopper']\nmodels=['dt']", "needs 'levels'"),
        ("[grid\n", "not valid TOML"),
        (
            "[grid]\nenvs=['hopper']\nlevels=['random']\nmodels=[{model='bc', seeds=[-1]}]",
            "model bc: seeds must be",
        ),
        (
            "[grid]\nenvs=['hopper']\nlevels=['random']\nmodels=['dt']\n[train]\nset={zz=1}",
            "unknown key 'zz'",
        ),
    ],
)
def test_bad_study_files(tmp_path, text, message):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(UserError, match=message):
        load_study(str(p))
    with pytest.raises(UserError, match="no study"):
        load_study("no-such-study")


@pytest.mark.slow
def test_study_runs_resumes_and_reports(cli, tmp_path):
    out = tmp_path / "out"
    r = cli("study", tiny(tmp_path), "--out", out)
    assert r.code == 0, r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert [c["status"] for c in state.values()] == ["done", "done"]
    assert (out / "report" / "report.html").is_file()
    assert (out / "datasets" / "hopper-random.hdf5").is_file()
    first = sweeps(out)
    # again, as a fresh clone of a study published under docs/results has it: run.json,
    # metrics and sweeps, no weights, checkpoints or datasets (.gitignore): nothing to redo,
    # nothing collected
    for p in [*out.glob("runs/**/*.safetensors"), *out.glob("runs/*/checkpoint.pt")]:
        p.unlink()
    shutil.rmtree(out / "datasets")
    made = json.loads((out / "study.json").read_text())["cells"]
    r = cli("study", tiny(tmp_path), "--out", out)
    assert r.code == 0
    assert not (out / "datasets").exists() or not list((out / "datasets").iterdir())
    assert " done 2 cells: trained and swept before, nothing to do" in r.err  # one log line
    assert r.err.count("+00:00 done ") == 1
    state = json.loads((out / "study.json").read_text())["cells"]
    assert state == made  # each done cell keeps the record of the run that made it
    assert all(c["resumed"] == "trained from scratch" for c in state.values())
    for name, c in state.items():  # the training time of the earlier session, not ~0 s
        run = json.loads((out / "runs" / name / "run.json").read_text())
        assert c["train_s"] == pytest.approx(run["training_s"], abs=0.1) and c["train_s"] > 0
    for k, v in sweeps(out).items():
        pd.testing.assert_frame_equal(v, first[k])
    # a cell that was training when its session stopped, in such a clone (running, no
    # checkpoint, no sweep): trained again from step 0 to the same results
    run = out / "runs" / "hopper-random__dt__seed0"
    meta = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**meta, "status": "running"}))
    shutil.rmtree(run / "sweep")
    r = cli("study", tiny(tmp_path), "--out", out)
    assert r.code == 0, r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert state[run.name]["resumed"] == "trained from scratch"
    assert state[run.name]["updated_at"] > made[run.name]["updated_at"]
    assert state["hopper-random__ddt__seed0"] == made["hopper-random__ddt__seed0"]
    for k, v in sweeps(out).items():
        pd.testing.assert_frame_equal(v, first[k])


def test_an_invalid_cell_config_fails_the_study_before_any_work(cli, tmp_path):
    variants = "variants = [{}, { n_head = 3 }]"  # width 32 is no multiple of 3 heads
    out = tmp_path / "out"
    r = cli("study", tiny(tmp_path, variants=variants), "--out", out)
    assert r.code == 2 and "multiple of heads" in r.err and "n_head-3" in r.err
    assert not out.exists()


def test_a_failing_cell_is_recorded_and_the_others_go_on(cli, tmp_path, monkeypatch):
    import dtbench.study.cells as cells

    real = cells.run_cell

    def flaky(job):
        if "ddt" in job.cell:
            return {"status": "failed", "error": "injected failure"}
        return real(job)

    monkeypatch.setattr(cells, "run_cell", flaky)
    out = tmp_path / "out"
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 1
    state = json.loads((out / "study.json").read_text())["cells"]
    failed = {k for k, c in state.items() if c["status"] == "failed"}
    assert failed == {k for k in state if "ddt" in k} and len(failed) == 1
    assert sum(c["status"] == "done" for c in state.values()) == 1


@pytest.mark.slow
def test_killed_study_workers_exit_with_their_parent(tmp_path):
    """Kill only the study's main process while one worker is idle (its short cell done)
    and the other busy: neither may linger."""
    study = tiny(tmp_path, steps=20, variants="variants = [{}, { steps = 4000 }]")
    out = tmp_path / "out"
    env = {**os.environ, "DTBENCH_HOME": str(tmp_path / "home")}
    cmd = [sys.executable, "-m", "dtbench", "study", str(study), "--out", str(out)]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(out.glob("runs/*/sweep/sweep.json"))) < 2:
        time.sleep(0.05)  # the two 20-step cells (dt, ddt) are swept, the long ones run
    kids = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()
    workers = [int(c) for c in kids if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2
    p.kill()
    p.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.2)
    assert not [w for w in workers if Path(f"/proc/{w}").exists()]


@pytest.mark.slow
def test_sigterm_stops_a_study_at_once(tmp_path):
    """`kill PID` (SIGTERM) on the study process: it exits within seconds, not when the
    running cells end (and the queued ones after them), and its workers are gone. What a
    stopped study resumes from is tested with SIGKILL below."""
    import torch

    study = tiny(tmp_path, steps=4000)
    out = tmp_path / "out"
    env = {**os.environ, "DTBENCH_HOME": str(tmp_path / "home")}
    cmd = [sys.executable, "-m", "dtbench", "study", str(study), "--out", str(out)]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("runs/*/checkpoint.pt")):
        time.sleep(0.05)
    kids = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()
    workers = [int(c) for c in kids if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2
    p.terminate()
    try:
        assert p.wait(timeout=30) == 128 + signal.SIGTERM
    finally:
        p.kill()  # when it did not stop: its workers follow it
    deadline = time.time() + 15
    while time.time() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.2)
    assert not [w for w in workers if Path(f"/proc/{w}").exists()]
    state = json.loads((out / "study.json").read_text())["cells"]
    assert all(c["status"] != "done" for c in state.values())
    ckpts = [torch.load(c, weights_only=False)["step"] for c in out.glob("runs/*/checkpoint.pt")]
    assert ckpts and max(ckpts) < 4000  # stopped mid-training, not run to the end


@pytest.mark.slow
def test_killed_study_restarts_to_the_same_results(tmp_path):
    study = tiny(tmp_path, steps=200)
    ref = tmp_path / "ref"
    run_study(load_study(str(study)), ref, workers=1)  # in this process: the same results
    out = tmp_path / "killed"
    shutil.copytree(ref / "datasets", out / "datasets")  # killed while training, not collecting
    env = {**os.environ, "DTBENCH_HOME": str(tmp_path / "home")}
    cmd = [sys.executable, "-m", "dtbench", "study", str(study), "--out", str(out)]
    p = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("runs/*/checkpoint.pt")):
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)  # the study and its worker processes, as a stop would
    p.wait()
    ckpts = list(out.glob("runs/*/checkpoint.pt"))
    assert ckpts, "the study was killed before any checkpoint"
    state = json.loads((out / "study.json").read_text())["cells"]
    assert any(c["status"] != "done" for c in state.values())
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    state = json.loads((out / "study.json").read_text())["cells"]
    assert any(c["resumed"].startswith("resumed at step") for c in state.values()), state
    a, b = sweeps(ref), sweeps(out)
    assert a.keys() == b.keys()
    for k in a:
        pd.testing.assert_frame_equal(a[k], b[k])


@pytest.mark.slow
def test_ray_executor_runs_the_smoke_study_like_the_local_one(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    from dtbench.study import cells as cells_module

    real = cells_module.run_cell

    def run_cell(job):  # shipped to the Ray worker by value: it reports its priority
        return {**real(job), "niceness": os.nice(0)}

    monkeypatch.setattr(cells_module, "run_cell", run_cell)
    monkeypatch.delenv("RAY_worker_niceness", raising=False)

    def small():  # two of the smoke study's cells: Ray's start dominates the test's time
        s = load_study("smoke")
        s.cells = [c for c in s.cells if c.seed == 0 and c.model in ("dt", "ddt")]
        return s

    cells = run_study(small(), tmp_path / "ray", executor="ray")
    assert len(cells) == 2 and all(c["status"] == "done" for c in cells.values())
    # a Ray started by the study runs its cells at the study's priority, not Ray's default
    # niceness 15 (at which they crawl beside any other load)
    assert {c["niceness"] for c in cells.values()} == {os.nice(0)}
    monkeypatch.setattr(cells_module, "run_cell", real)
    # the same cells through the local executor (in this process) give the same tables
    shutil.copytree(tmp_path / "ray" / "datasets", tmp_path / "local" / "datasets")
    run_study(small(), tmp_path / "local", workers=1)
    a, b = sweeps(tmp_path / "local"), sweeps(tmp_path / "ray")
    assert len(a) == 2
    for k in a:
        pd.testing.assert_frame_equal(a[k], b[k])


def test_a_dead_worker_fails_its_cells_not_the_study(tmp_path, monkeypatch):
    """A worker killed mid-cell (as by the OOM killer) is recorded; the study returns."""
    import dtbench.study.cells as runner

    study = load_study(str(tiny(tmp_path)))
    monkeypatch.setattr(runner, "run_cell", _die)
    cells = run_study(study, tmp_path / "out")
    assert all(
        c["status"] == "failed" and "worker process died" in c["error"] for c in cells.values()
    )


def _die(job):
    os._exit(9)


def test_env_filter_runs_part_of_a_study_and_keeps_the_rest(cli, tmp_path):
    two = tmp_path / "two.toml"
    two.write_text(
        tiny(tmp_path)
        .read_text()
        .replace('envs = ["hopper"]', 'envs = ["hopper", "walker2d"]')
        .replace('models = ["dt", "ddt"]', 'models = ["dt"]')
    )
    out = tmp_path / "out"
    r = cli("study", two, "--out", out, "--env", "hopper", "--workers", "1")
    assert r.code == 0, r.err
    doc = json.loads((out / "study.json").read_text())
    state = doc["cells"]
    assert state["hopper-random__dt__seed0"]["status"] == "done"
    assert state["walker2d-random__dt__seed0"]["status"] == "pending"
    assert not (out / "datasets" / "walker2d-random.hdf5").exists()
    assert doc["datasets"]["hopper-random"]["transitions"] == 2000
    assert doc["datasets"]["hopper-random"]["collect_s"] > 0
    cell = state["hopper-random__dt__seed0"]
    assert cell["train_s"] > 0 and cell["sweep_s"] > 0
    assert "1/1 cells done (1/2 in the study)" in r.err
    assert " done hopper-random__dt__seed0: trained from scratch (train " in r.err  # the log line

    r = cli("study", two, "--out", out, "--env", "walker2d")
    assert r.code == 0, r.err
    assert "done walker2d-random__dt__seed0" in r.err and "done hopper" not in r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert [c["status"] for c in state.values()] == ["done", "done"]
    assert state["hopper-random__dt__seed0"]["resumed"] == "trained from scratch"  # untouched

    r = cli("study", two, "--out", out, "--env", "halfcheetah")
    assert r.code == 2 and "not in study" in r.err
    r = cli("study", two, "--out", out, "--workers", "0")
    assert r.code == 2 and "--workers" in r.err


def test_a_model_table_runs_at_its_own_seeds(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        "[grid]\nenvs=['hopper']\nlevels=['random', 'medium']\nseeds=[0, 1, 2, 3, 4]\n"
        "models=['dt', {model='dt', context=1, seeds=[0, 1, 2]}, {model='bc', seeds=[7]}]"
    )
    s = load_study(str(p))
    by = {}
    for c in s.cells:
        by.setdefault((c.model, c.context), set()).add(c.seed)
    assert by == {("dt", None): {0, 1, 2, 3, 4}, ("dt", 1): {0, 1, 2}, ("bc", None): {7}}
    assert len(s.cells) == 2 * (5 + 3 + 1)
    assert len({c.name for c in s.cells}) == len(s.cells)


def test_a_model_table_runs_on_its_own_datasets(tmp_path):
    """`datasets` limits one configuration to some of the grid's datasets (a context
    ablation on two of nine); a dataset no cell uses is not collected; a name outside the
    grid is refused."""
    p = tmp_path / "s.toml"
    grid = "[grid]\nenvs=['hopper', 'walker2d']\nlevels=['random', 'medium']\nseeds=[0]\n"
    p.write_text(
        grid + "models=['dt', {model='dt', context=5, match_targets=20, seeds=[0, 1], "
        "datasets=['hopper-medium', 'walker2d-random']}]"
    )
    s = load_study(str(p))
    k5 = sorted((c.dataset, c.seed) for c in s.cells if c.context == 5)
    assert k5 == [("hopper-medium", 0), ("hopper-medium", 1)] + [
        ("walker2d-random", 0),
        ("walker2d-random", 1),
    ]
    assert len(s.cells) == 4 + 4 and len(s.datasets) == 4
    p.write_text(grid + "models=[{model='bc', datasets=['walker2d-medium']}]")
    assert load_study(str(p)).datasets == [("walker2d", "medium")]
    for bad in ("['hopper-expert']", "[]", "'hopper-medium'"):
        p.write_text(grid + f"models=[{{model='bc', datasets={bad}}}]")
        with pytest.raises(UserError, match="datasets must be a non-empty list of the grid's"):
            load_study(str(p))


def test_cells_run_seed_major():
    from dtbench.study.runner import select_cells

    s = load_study("seed-study-cpu")
    order = select_cells(s, None)
    assert len(order) == len(s.cells) == 72
    assert {c.seed for c in order[:24]} == {0} and {c.seed for c in order[-24:]} == {2}
    hop = select_cells(s, ["hopper"])
    assert len(hop) == 36 and all(c.env == "hopper" for c in hop)
    assert {(c.level, c.model, c.context) for c in hop[:12]} == {
        (c.level, c.model, c.context) for c in hop if c.seed == 0
    }
    # --dataset: one level's cells, alone or with --env (the cells of both)
    mr = select_cells(s, None, ["hopper-medium-replay"])
    assert mr and {c.dataset for c in mr} == {"hopper-medium-replay"}
    assert [c.name for c in select_cells(s, ["hopper"], ["hopper-medium-replay"])] == [
        c.name for c in mr
    ]
    assert len(select_cells(s, None, ["hopper-medium-replay", "halfcheetah-medium"])) == 2 * len(mr)
    with pytest.raises(UserError, match=r"--dataset hopper-expert: not in study seed-study-cpu"):
        select_cells(s, None, ["hopper-expert", "hopper-medium-replay"])
    with pytest.raises(UserError, match="no cell of the study is of both --env and --dataset"):
        select_cells(s, ["halfcheetah"], ["hopper-medium-replay"])


@pytest.mark.slow
def test_a_second_study_on_the_same_directory_is_refused(cli, tmp_path):
    """While one process holds the study directory, another run exits 2 and writes nothing."""
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; "
            "from dtbench.study.state import lock_study as _lock; "
            "l = _lock(Path(sys.argv[1])); print('locked', flush=True); time.sleep(60)",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
        assert r.code == 2 and "in use by another study (pid" in r.err
        assert not (out / "study.json").exists()
    finally:
        holder.kill()
        holder.wait()
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)  # the dead holder's lock is gone
    assert r.code == 0, r.err


def test_the_end_report_is_written_under_the_study_lock(tmp_path, monkeypatch):
    """The report reads every run folder: another study process must not be able to take the
    directory and start writing cells until it is written."""
    import dtbench.study.cells as cells_module
    import dtbench.study.runner as runner
    from dtbench.study.state import lock_study

    out, seen = tmp_path / "out", []

    def report(study, where):  # stands in for the report: is the directory still taken?
        with pytest.raises(UserError, match="in use by another study"):
            lock_study(where)
        seen.append(where)

    monkeypatch.setattr(cells_module, "run_cell", _die)  # cells fail fast: no training
    monkeypatch.setattr(runner, "write_study_report", report)
    run_study(load_study(str(tiny(tmp_path))), out, report=True)
    assert seen == [out]
    lock_study(out).close()  # released once the study returns
    seen.clear()
    run_study(load_study(str(tiny(tmp_path))), out)  # report=False: none
    assert seen == []


@pytest.mark.slow
def test_status_reports_a_study_without_running_it(cli, tmp_path):
    out = tmp_path / "out"
    r = cli("study", tiny(tmp_path), "--out", out, "--status")
    assert r.code == 2 and "no study in" in r.err
    assert cli("study", tiny(tmp_path), "--out", out, "--workers", 1).code == 0
    before = (out / "study.json").read_text()
    r = cli("study", tiny(tmp_path), "--out", out, "--status")
    assert r.code == 0, r.err
    assert "2 done" in r.out and "hopper-random: 2,000 transitions" in r.out
    assert "no study process runs here now" in r.out
    state = json.loads(before)["cells"]
    for name, c in state.items():  # whole names, each with its training seconds
        line = next(ln for ln in r.out.splitlines() if name in ln)
        assert f"{c['train_s']:,.0f}" in line and "done" in line
    assert (out / "study.json").read_text() == before  # read-only
    assert "left:" not in r.out
    # what each env's cells were made on: the machine a later session must match
    meta = json.loads((out / "runs" / "hopper-random__dt__seed0" / "run.json").read_text())
    m = meta["machine"]
    kind = f"{m['cpu']} ({m['cpu_id']}, {m['isa']})"  # one model name covers several kinds
    assert f"hopper cells trained in {meta['precision']} (2); CPU: {kind} (2)" in r.out


def test_status_gives_the_time_left_at_this_kind_of_machines_pace_too(cli, tmp_path):
    """The estimate pools every machine a study met; where this kind of machine made done
    cells beside twins made elsewhere, --status also gives it at this kind's pace, env by env
    (each env is made on its own kinds): hopper 3x slower here, walker2d 2x faster, so the
    2,000 + 750 s left become 6,000 + 375 s (not the pooled median pace 1.75 on both); and
    it says nothing more where this kind made none."""
    from dtbench.provenance import machine

    out = tmp_path / "out"
    elsewhere, here = {"cpu": "Elsewhere"}, machine()
    made = {
        "hopper-medium__dt__seed0": (1000.0, elsewhere),
        "hopper-medium__dt__seed1": (3000.0, here),
        "walker2d-medium__dt__seed0": (1000.0, elsewhere),
        "walker2d-medium__dt__seed1": (500.0, here),
    }
    cells = {}
    for name, (train_s, where) in made.items():
        run = out / "runs" / name
        run.mkdir(parents=True)
        meta = {"precision": "fp32", "machine": where, "config": {"steps": 100}}
        (run / "run.json").write_text(json.dumps(meta))
        cells[name] = {"status": "done", "train_s": train_s, "sweep_s": 0.0}
    cells["hopper-medium__dt__seed2"] = {"status": "pending"}  # 2,000 s: median of 1,000, 3,000
    cells["walker2d-medium__dt__seed2"] = {"status": "pending"}  # 750 s
    (out / "study.json").write_text(json.dumps({"name": "tiny", "cells": cells}))
    r = cli("study", tiny(tmp_path), "--out", out, "--status")
    assert r.code == 0, r.err
    assert "left: 2 cells, ≈ 0.8 core-hours" in r.out  # 2,750 s
    line = next(ln for ln in r.out.splitlines() if ln.startswith("on this kind of machine"))
    assert "in fp32: ≈ 1.8 core-hours" in line and "×2.32" in line  # 6,375 s
    for name in ("hopper-medium__dt__seed1", "walker2d-medium__dt__seed1"):
        meta["machine"] = {"cpu": "Another"}  # this kind made nothing: no such line
        (out / "runs" / name / "run.json").write_text(json.dumps(meta))
    r = cli("study", tiny(tmp_path), "--out", out, "--status")
    assert r.code == 0 and "left: 2 cells" in r.out and "on this kind of machine" not in r.out


def test_a_dead_studys_running_cells_read_as_pending_not_running(tmp_path):
    """A study run on one env leaves another env's cells as a dead study left them: the new
    process (which holds the lock) and --status without a process say pending, not running."""
    from dtbench.study.state import StateFile, lock_study, study_status

    study = load_study(str(tiny(tmp_path)))
    dt, ddt = (c.name for c in study.cells)
    out = tmp_path / "out"
    out.mkdir()
    (out / "study.json").write_text(
        json.dumps({"cells": {dt: {"status": "running"}, ddt: {"status": "failed"}}})
    )
    assert study_status(out)["counts"] == {"pending": 1, "failed": 1}  # no process holds it
    lock = lock_study(out)
    try:  # a live study's running cell is running
        assert study_status(out)["counts"] == {"running": 1, "failed": 1}
        state = StateFile(out, study, now={ddt})  # a new process runs the ddt cell only
        assert state.cells[dt]["status"] == "pending" and state.cells[ddt]["status"] == "pending"
        state.update(ddt, status="done")
        state = StateFile(out, study, now={dt})
        assert state.cells[ddt]["status"] == "done"  # a finished cell keeps its state
    finally:
        lock.close()


def test_a_cell_found_done_keeps_the_record_of_the_run_that_made_it(tmp_path):
    """Re-running a study must not rewrite how its done cells were made, nor when: only a
    cell study.json has no done record of (its run made elsewhere) reads "nothing to do"."""
    from dtbench.study.state import StateFile

    study = load_study(str(tiny(tmp_path)))
    dt, ddt = (c.name for c in study.cells)
    out = tmp_path / "out"
    out.mkdir()
    made = {"status": "done", "resumed": "resumed at step 11000", "updated_at": "T0", "wall_s": 9}
    (out / "study.json").write_text(
        json.dumps({"cells": {dt: made, ddt: {"status": "failed", "error": "x"}}})
    )
    state = StateFile(out, study, now={dt, ddt})
    found = {"status": "done", "resumed": "nothing to do", "train_s": 5.0}
    state.found_done(dt, found)
    state.found_done(ddt, found)
    cells = json.loads((out / "study.json").read_text())["cells"]
    assert cells[dt] == made
    assert cells[ddt]["resumed"] == "nothing to do" and cells[ddt]["updated_at"] != "T0"
    assert cells[ddt]["status"] == "done" and cells[ddt]["train_s"] == 5.0


def test_status_estimates_the_time_left_from_done_cells_of_the_same_config(tmp_path):
    from dtbench.study.state import _time_left

    cells = {
        "hopper-medium__dt__seed0": {"status": "done", "train_s": 100.0, "sweep_s": 10.0},
        "walker2d-medium__dt__seed0": {"status": "done", "train_s": 300.0, "sweep_s": 10.0},
        "hopper-medium__dt__seed1": {"status": "pending"},
        "hopper-medium__dt__seed2": {"status": "running"},
        "hopper-medium__bc__seed0": {"status": "pending"},  # no done bc: not counted
    }
    run = tmp_path / "runs" / "hopper-medium__dt__seed2"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"config": {"steps": 400}}))
    left = _time_left(tmp_path, cells, {"hopper-medium__dt__seed2": 300})  # 3/4 trained
    assert left["hopper"]["s"] == pytest.approx(110.0 + 110.0 / 4)  # hopper's own dt cells
    assert left["hopper"]["cells"] == 3 and left["hopper"]["unknown"] == 1
    # an env with done cells of the config goes by them; one without, by every env's
    cells |= {"walker2d-medium-expert__dt__seed1": {"status": "pending"}}
    cells |= {"halfcheetah-medium__dt__seed0": {"status": "pending"}}
    left = _time_left(tmp_path, cells, {"hopper-medium__dt__seed2": 300})
    assert left["walker2d"] == {"cells": 1, "s": pytest.approx(310.0), "unknown": 0}
    assert left["halfcheetah"] == {"cells": 1, "s": pytest.approx(210.0), "unknown": 0}
    assert left["hopper"]["s"] == pytest.approx(110.0 + 110.0 / 4)


@pytest.mark.slow
def test_done_cells_are_recorded_at_once_started_ones_go_first_and_running_shows(tmp_path):
    """A re-run study marks finished cells done before any worker starts (they are not
    queued behind the others), runs the cells a stopped study had begun first, and reports
    each cell as running while a worker is on it."""
    import shutil

    from dtbench.study.runner import cell_job, order_jobs, select_cells

    text = tiny(tmp_path).read_text().replace("seeds = [0]", "seeds = [0, 1]")
    (tmp_path / "four.toml").write_text(text)
    study = load_study(str(tmp_path / "four.toml"))
    out = tmp_path / "out"
    run_study(study, out, workers=1)
    names = [c.name for c in select_cells(study, None)]
    assert names == [
        "hopper-random__dt__seed0",
        "hopper-random__ddt__seed0",
        "hopper-random__dt__seed1",
        "hopper-random__ddt__seed1",
    ]
    shutil.rmtree(out / "runs" / names[0])  # never started
    shutil.rmtree(out / "runs" / names[3] / "sweep")  # trained, not swept: begun

    events = []
    jobs = [
        cell_job(study, c, out / "datasets" / "hopper-random.hdf5", out / "runs" / c.name)
        for c in select_cells(study, None)
    ]
    todo = order_jobs(jobs, lambda name, info: events.append((name, info["status"])))
    assert [j.cell for j in todo] == [names[3], names[0]]
    assert events == [(names[1], "done"), (names[2], "done")]

    seen: dict[str, list[str]] = {}

    def live(cells):
        for name, c in cells.items():
            states = seen.setdefault(name, [])
            if not states or states[-1] != c.get("status"):
                states.append(c.get("status"))

    cells = run_study(study, out, live=live, workers=2)
    assert all(c["status"] == "done" for c in cells.values())
    for name in (names[1], names[2]):  # done from the start, never queued
        assert "queued" not in seen[name] and seen[name][-1] == "done"
        assert cells[name]["resumed"] == "trained from scratch"  # the first run's record
        assert cells[name]["sweep_s"] > 0 and cells[name]["train_s"] > 0  # from the run's files
    for name in (names[0], names[3]):
        assert seen[name][-3:] == ["queued", "running", "done"], seen[name]
    assert cells[names[3]]["resumed"] == "trained before"
    assert cells[names[0]]["resumed"] == "trained from scratch"


@pytest.mark.slow
def test_a_cell_whose_folder_holds_another_config_is_refused_not_overwritten(cli, tmp_path):
    out = tmp_path / "out"
    assert cli("study", tiny(tmp_path), "--out", out, "--workers", 1).code == 0
    weights = {p: p.read_bytes() for p in out.glob("runs/*/model.safetensors")}
    r = cli("study", tiny(tmp_path, steps=60, name="longer.toml"), "--out", out, "--workers", 1)
    assert r.code == 1
    state = json.loads((out / "study.json").read_text())["cells"]
    assert all(
        c["status"] == "failed" and "another config than the study's cell" in c["error"]
        for c in state.values()
    )
    assert weights and all(p.read_bytes() == b for p, b in weights.items())  # untouched


def test_a_study_sweeps_the_kept_checkpoints_of_each_cell(cli, tmp_path):
    """keep_checkpoints in [train] set: every cell is swept at those steps too (budget
    curves), a re-run finds them all done, and the report has a cell per step."""
    text = (
        tiny(tmp_path)
        .read_text()
        .replace(
            "set = { checkpoint_every = 20, log_every = 20 }",
            "set = { checkpoint_every = 20, log_every = 20, keep_checkpoints = [10, 20] }",
        )
        .replace('models = ["dt", "ddt"]', 'models = ["dt"]')
    )
    path = tmp_path / "budget.toml"
    path.write_text(text)
    out = tmp_path / "out"
    r = cli("study", path, "--out", out, "--workers", 1)
    assert r.code == 0, r.err
    run = out / "runs" / "hopper-random__dt__seed0"
    assert {p.name for p in run.glob("sweep*")} == {"sweep", "sweep-step10", "sweep-step20"}
    state = json.loads((out / "study.json").read_text())
    made = state["cells"][run.name]
    r = cli("study", path, "--out", out, "--workers", 1)
    assert r.code == 0 and "nothing to do" in r.err
    labels = set(pd.read_csv(out / "report" / "tables" / "scores.csv").label)
    assert labels == {"dt K=5", "dt K=5 (weights=step 10)", "dt K=5 (weights=step 20)"}
    assert json.loads((out / "study.json").read_text())["cells"][run.name] == made
    # a done cell study.json has no record of: its sweep time is its sweeps' own, all of them
    del state["cells"][run.name]
    (out / "study.json").write_text(json.dumps(state))
    r = cli("study", path, "--out", out, "--workers", 1)
    assert r.code == 0 and "nothing to do" in r.err
    walls = [
        json.loads((p / "sweep.json").read_text())["protocol"]["wall_s"] for p in run.glob("sweep*")
    ]
    cell = json.loads((out / "study.json").read_text())["cells"][run.name]
    assert cell["resumed"] == "nothing to do"
    assert cell["sweep_s"] == pytest.approx(sum(walls), abs=0.2)  # every sweep of the cell
    # trained, one kept step's sweep lost: redone from the kept weights, no dataset collected
    before = pd.read_csv(run / "sweep-step10" / "sweep.csv")
    shutil.rmtree(run / "sweep-step10")
    shutil.rmtree(out / "datasets")
    r = cli("study", path, "--out", out, "--workers", 1)
    assert r.code == 0, r.err
    assert not (out / "datasets").exists() or not list((out / "datasets").iterdir())
    assert json.loads((out / "study.json").read_text())["cells"][run.name]["resumed"] == (
        "trained before"
    )
    pd.testing.assert_frame_equal(pd.read_csv(run / "sweep-step10" / "sweep.csv"), before)


def _other(precision: str) -> str:
    return "fp32" if precision != "fp32" else "bf16 autocast"


def test_a_study_refuses_a_cell_at_another_precision_than_its_done_cells(cli, tmp_path):
    """A study resumed on another kind of machine (bf16 "auto": bf16 autocast with AMX,
    AVX-512 BF16 or CUDA, fp32 elsewhere) would pool cells of two precisions: refused before
    any work, with exit 2; at the done cells' precision it goes on."""
    out = tmp_path / "out"
    assert cli("study", tiny(tmp_path), "--out", out, "--workers", 1).code == 0
    dt, ddt = out / "runs" / "hopper-random__dt__seed0", out / "runs" / "hopper-random__ddt__seed0"
    here = json.loads((dt / "run.json").read_text())["precision"]
    shutil.rmtree(ddt)  # a cell left to train
    meta = json.loads((dt / "run.json").read_text())
    (dt / "run.json").write_text(json.dumps({**meta, "precision": _other(here)}))
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 2, r.err
    assert f"1 hopper cells of this study trained in {_other(here)} (e.g. {dt.name})" in r.err
    assert f"{ddt.name} would train in {here}" in r.err
    assert not ddt.exists()  # nothing trained
    # a run made before run.json recorded its precision: its sweeps tell
    del meta["precision"]
    (dt / "run.json").write_text(json.dumps(meta))
    sweep = json.loads((dt / "sweep" / "sweep.json").read_text())
    sweep["protocol"]["precision"] = "fp32" if here != "fp32" else "bf16 weights"
    (dt / "sweep" / "sweep.json").write_text(json.dumps(sweep))
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 2 and f"trained in {_other(here)}" in r.err and not ddt.exists()
    # the same machine kind as the done cells: the study goes on
    sweep["protocol"]["precision"] = "fp32" if here == "fp32" else "bf16 weights"
    (dt / "sweep" / "sweep.json").write_text(json.dumps(sweep))
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 0, r.err
    assert json.loads((ddt / "run.json").read_text())["precision"] == here


def test_bf16_on_lets_an_env_made_in_bf16_go_on_where_auto_means_fp32(cli, tmp_path, monkeypatch):
    """On a CPU without bf16 hardware "auto" trains in fp32, so an env made in bf16 is
    refused there; `--bf16 on` trains and sweeps its cells in bf16 on emulated matmuls,
    recorded as such, the cells' config kept. --bf16 off is refused where the cells are bf16,
    and a bad value is a one-line error."""
    from dtbench import device

    monkeypatch.setattr(device, "cpu_has_fast_bf16", lambda: False)  # auto: fp32 here
    out = tmp_path / "out"
    assert cli("study", tiny(tmp_path), "--out", out, "--workers", 1).code == 0
    dt, ddt = out / "runs" / "hopper-random__dt__seed0", out / "runs" / "hopper-random__ddt__seed0"
    meta = json.loads((dt / "run.json").read_text())
    assert meta["precision"] == "fp32" and "bf16_kernels" not in meta
    (dt / "run.json").write_text(json.dumps({**meta, "precision": "bf16 autocast"}))
    shutil.rmtree(ddt)  # a cell left to train, in an env made in bf16
    for args in ([], ["--bf16", "off"]):
        r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1, *args)
        assert r.code == 2 and "trained in bf16 autocast" in r.err and not ddt.exists()
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1, "--bf16", "maybe")
    assert r.code == 2 and "--bf16 must be on or off" in r.err and not ddt.exists()
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1, "--bf16", "on")
    assert r.code == 0, r.err
    made = json.loads((ddt / "run.json").read_text())
    assert made["precision"] == "bf16 autocast" and made["config"]["bf16"] == "auto"
    assert made["bf16_kernels"] == "emulated" and made["bf16_override"] == "on"
    protocol = json.loads((ddt / "sweep" / "sweep.json").read_text())["protocol"]
    assert protocol["precision"] == "bf16 weights" and protocol["bf16_kernels"] == "emulated"
    r = cli("study", tiny(tmp_path), "--out", out, "--status")
    assert "trained in bf16 autocast (1), bf16 autocast (emulated bf16 matmuls) (1)" in r.out


def test_precision_is_one_per_env_not_one_per_study(tmp_path):
    """Two envs of one study may come from two kinds of machine, one kind each: a walker2d
    cell in another precision than the done hopper cells goes on; a hopper cell does not,
    whichever envs the run selects."""
    from dtbench.study.cells import Job
    from dtbench.study.consistency import check_precision, precision_here

    def job(env: str, seed: int, precision: str | None = None) -> Job:
        run = tmp_path / f"{env}-medium__dt__seed{seed}"
        if precision is not None:
            run.mkdir()
            (run / "run.json").write_text(json.dumps({"precision": precision}))
        return Job(
            cell=run.name, env=env, run=str(run), dataset=str(tmp_path / f"{env}-medium.hdf5"),
            config={"bf16": "auto", "device": "cpu"}, targets=None, episodes=1, max_steps=None,
            threads=1,
        )  # fmt: skip

    done = job("hopper", 0, _other(precision_here(job("hopper", 9))))
    walker, hopper = job("walker2d", 0), job("hopper", 1)
    check_precision([done, walker, hopper], [walker])  # another env: goes on
    with pytest.raises(UserError, match="1 hopper cells of this study trained in") as e:
        check_precision([done, walker, hopper], [hopper, walker])
    assert "(here: --env walker2d)" in str(e.value)  # what this machine may run instead
    # the env's own cells at its precision, the other env's at another: goes on
    walker_done = job("walker2d", 1, precision_here(walker))
    check_precision([done, walker_done, walker], [walker])
    with pytest.raises(UserError, match="1 walker2d cells"):
        check_precision([job("walker2d", 2, _other(precision_here(walker))), walker], [walker])


def test_a_study_refuses_data_collected_again_that_differ_from_its_cells(cli, tmp_path):
    """A fresh machine collects a study's data again; on another kind of processor the same
    seed gives other trajectories. A cell trained on them would pool with cells trained on
    the first collection: refused, exit 2, the dataset and the done cells kept."""
    import h5py

    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import save
    from dtbench.envs import get_env

    out = tmp_path / "out"
    assert cli("study", tiny(tmp_path), "--out", out, "--workers", 1).code == 0
    ddt = out / "runs" / "hopper-random__ddt__seed0"
    shutil.rmtree(ddt)
    data = out / "datasets" / "hopper-random.hdf5"
    # other trajectories under the study's seed and size (as another processor makes them)
    save(build_dataset(get_env("hopper"), "random", 2000, seed=1), data)
    with h5py.File(data, "r+") as f:
        f.attrs["seed"] = 0
    before = data.read_bytes()
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 2, r.err
    assert "is not the hopper-random data 1 cells of this study trained on" in r.err
    assert not ddt.exists() and data.read_bytes() == before
    # collected here and refused: study.json keeps the record of the collection its cells
    # trained on, not the refused one's time
    import dtbench.behavior.levels as levels

    record = json.loads((out / "study.json").read_text())["datasets"]
    collect = levels.build_dataset
    data.unlink()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(levels, "build_dataset", lambda *a, seed, **kw: collect(*a, seed=1, **kw))
        r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 2 and "is not the hopper-random data" in r.err, r.err
    after = json.loads((out / "study.json").read_text())["datasets"]
    refused = after["hopper-random"].pop("refused_on")  # the refusals, under this machine
    assert record["hopper-random"].pop("refused_on") == refused and len(refused) == 1
    assert after == record
    # the study's own data again (a machine of the kind that made its cells): it goes on
    data.unlink()
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 0, r.err
    assert ddt.is_dir()


def test_data_of_another_machine_are_refused_before_the_next_collection(cli, tmp_path):
    """The check runs on each dataset once it is ready: a machine of another kind learns it
    after its first collection, not after collecting every level (minutes each at full size)."""
    import h5py

    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import save
    from dtbench.envs import get_env

    toml = tmp_path / "two.toml"
    toml.write_text(tiny(tmp_path).read_text().replace('["random"]', '["random", "medium"]'))
    out = tmp_path / "out"
    assert cli("study", toml, "--out", out, "--workers", 1).code == 0
    medium = out / "datasets" / "hopper-medium.hdf5"
    random = out / "datasets" / "hopper-random.hdf5"
    for level in ("random", "medium"):  # a cell left to train on each dataset
        shutil.rmtree(out / "runs" / f"hopper-{level}__ddt__seed0")
    medium.unlink()  # a fresh machine: both collected again, random first
    save(build_dataset(get_env("hopper"), "random", 2000, seed=1), random)
    with h5py.File(random, "r+") as f:
        f.attrs["seed"] = 0
    r = cli("study", toml, "--out", out, "--workers", 1)
    assert r.code == 2 and "is not the hopper-random data" in r.err, r.err
    assert "only the levels whose data match: --dataset ENV-LEVEL" in r.err
    assert not medium.exists()
    # a level whose data do match here goes on alone; the refused level is not touched
    before = random.read_bytes()
    r = cli("study", toml, "--out", out, "--workers", 1, "--dataset", "hopper-medium")
    assert r.code == 0, r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert state["hopper-medium__ddt__seed0"]["status"] == "done"
    assert state["hopper-random__ddt__seed0"]["status"] == "pending"
    assert not (out / "runs" / "hopper-random__ddt__seed0").exists()
    assert random.read_bytes() == before
    r = cli("study", toml, "--out", out, "--dataset", "hopper-expert")
    assert r.code == 2 and "--dataset hopper-expert: not in study" in r.err


def _refused_random(cli, tmp_path):
    """A two-level study with one cell left on each level, whose hopper-random data, found
    again, are not its cells' (other trajectories under the study's seed and size)."""
    import h5py

    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import save
    from dtbench.envs import get_env

    toml = tmp_path / "two.toml"
    toml.write_text(tiny(tmp_path).read_text().replace('["random"]', '["random", "medium"]'))
    out = tmp_path / "out"
    assert cli("study", toml, "--out", out, "--workers", 1).code == 0
    for level in ("random", "medium"):
        shutil.rmtree(out / "runs" / f"hopper-{level}__ddt__seed0")
    random = out / "datasets" / "hopper-random.hdf5"
    save(build_dataset(get_env("hopper"), "random", 2000, seed=1), random)
    with h5py.File(random, "r+") as f:
        f.attrs["seed"] = 0
    return toml, out, random


def test_skip_refused_runs_the_levels_whose_data_match_and_remembers_the_others(cli, tmp_path):
    """`--skip-refused`: the refused level's cells stay pending, named, and the rest run (exit
    0); the refusal is kept in study.json under this kind of machine, so that the next run of
    that kind skips the level without collecting it, while a run without the flag collects
    and checks again (exit 2)."""
    import dtbench.behavior.levels as levels
    from dtbench.data.format import load
    from dtbench.study.consistency import machine_kind
    from dtbench.train.rundir import content_fingerprint

    toml, out, random = _refused_random(cli, tmp_path)
    before = random.read_bytes()
    r = cli("study", toml, "--out", out, "--workers", 1, "--skip-refused")
    assert r.code == 0, r.err
    assert "skipped hopper-random: " in r.err and "is not the hopper-random data" in r.err
    assert "--skip-refused: 1 cells skipped" in r.err and "3/4 cells done" in r.err
    doc = json.loads((out / "study.json").read_text())
    cells = doc["cells"]
    assert cells["hopper-medium__ddt__seed0"]["status"] == "done"
    assert cells["hopper-random__ddt__seed0"]["status"] == "pending"
    assert "other data here" in cells["hopper-random__ddt__seed0"]["skipped"]
    assert not (out / "runs" / "hopper-random__ddt__seed0").exists()
    assert random.read_bytes() == before
    refused = doc["datasets"]["hopper-random"]["refused_on"]
    # random data need no BLAS: no kernels to try them on
    assert refused == {
        machine_kind(): {"fingerprint": content_fingerprint(load(random)), "kernels": []}
    }
    assert "transitions" in doc["datasets"]["hopper-random"]  # its cells' collection kept
    r = cli("study", toml, "--out", out, "--status")
    assert f"dataset hopper-random: collected on {machine_kind()} as" in r.out, r.out
    # a fresh machine of this kind: skipped at once, nothing collected
    random.unlink()

    def no_collection(*a, **kw):
        raise AssertionError("collected a dataset refused before on this kind of machine")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(levels, "build_dataset", no_collection)
        r = cli("study", toml, "--out", out, "--workers", 1, "--skip-refused")
    assert r.code == 0 and "was refused before" in r.err, r.err
    assert not random.exists()
    # without the flag the study collects and checks (its own data here now) and goes on
    r = cli("study", toml, "--out", out, "--workers", 1)
    assert r.code == 0, r.err
    cells = json.loads((out / "study.json").read_text())["cells"]
    assert cells["hopper-random__ddt__seed0"]["status"] == "done"
    assert "skipped" not in cells["hopper-random__ddt__seed0"]


def test_skip_refused_passes_over_an_env_at_another_precision(cli, tmp_path):
    """An env whose done cells trained in another precision than this machine gives: with
    `--skip-refused` its cells stay pending, named, nothing trained, exit 0; without, exit 2
    with the flag named in the error."""
    out = tmp_path / "out"
    assert cli("study", tiny(tmp_path), "--out", out, "--workers", 1).code == 0
    dt, ddt = out / "runs" / "hopper-random__dt__seed0", out / "runs" / "hopper-random__ddt__seed0"
    meta = json.loads((dt / "run.json").read_text())
    (dt / "run.json").write_text(json.dumps({**meta, "precision": _other(meta["precision"])}))
    shutil.rmtree(ddt)
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1)
    assert r.code == 2 and "--skip-refused runs what this machine can" in r.err, r.err
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1, "--skip-refused")
    assert r.code == 0, r.err
    other = _other(meta["precision"])
    assert f"skipped hopper: 1 hopper cells of this study trained in {other}" in r.err, r.err
    assert "1/2 cells done" in r.err and not ddt.exists()
    cell = json.loads((out / "study.json").read_text())["cells"][ddt.name]
    assert cell["status"] == "pending" and "another precision" in cell["skipped"]


# --- --time-limit: start only the cells that fit -------------------------------------


class _Job:  # what the executors read of a Job
    def __init__(self, cell):
        self.cell = cell


def _instant(job):
    return {"status": "done", "train_s": 1.0}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_time_limit_starts_only_the_cells_that_fit(monkeypatch, workers):
    """A worker that frees takes the first cell in order that fits, skipping one that does
    not; what fits nothing is returned, pending, never started."""
    import dtbench.study.cells as cells
    from dtbench.study.executors import local_executor

    monkeypatch.setattr(cells, "run_cell", _instant)
    jobs = [_Job(n) for n in ("a-long", "b", "c-long", "d")]
    events = []
    held = local_executor(
        jobs,
        1,
        lambda name, info: events.append((name, info["status"])),
        workers,
        fits=lambda job: not job.cell.endswith("long"),
    )
    assert [j.cell for j in held] == ["a-long", "c-long"]
    final = {name: st for name, st in events}
    assert final == {"a-long": "pending", "b": "done", "c-long": "pending", "d": "done"}
    assert ("a-long", "running") not in events and ("c-long", "running") not in events
    # without a limit every cell runs, in order
    events.clear()
    assert local_executor(jobs, 1, lambda n, i: events.append((n, i["status"])), workers) == []
    done = [n for n, st in events if st == "done"]
    assert sorted(done) == [j.cell for j in jobs]
    if workers == 1:
        assert done == [j.cell for j in jobs]


@pytest.mark.parametrize("workers", [1, 2])
def test_with_fill_a_worker_no_cell_fits_takes_one_that_gets_to_a_checkpoint(monkeypatch, workers):
    """--fill: the cells that finish in time go first; then a worker takes the first cell
    in order that reaches a checkpoint in the time left; a cell that does neither waits."""
    import dtbench.study.cells as cells
    from dtbench.study.executors import local_executor

    monkeypatch.setattr(cells, "run_cell", _instant)
    jobs = [_Job(n) for n in ("a-long", "b-huge", "c-long", "d")]
    done = []
    held = local_executor(
        jobs,
        1,
        lambda name, info: info["status"] == "done" and done.append(name),
        workers,
        fits=lambda job: job.cell == "d",
        advances=lambda job: job.cell.endswith("long"),
    )
    assert [j.cell for j in held] == ["b-huge"]
    assert sorted(done) == ["a-long", "c-long", "d"]
    if workers == 1:
        assert done == ["d", "a-long", "c-long"]


def test_time_limit_fits_goes_by_the_done_cells_of_each_configuration(tmp_path):
    from types import SimpleNamespace

    from dtbench.study.runner import time_limit_fits

    cells = {
        "hopper-medium__dt__seed0": {"status": "done", "train_s": 90.0, "sweep_s": 10.0},
        "hopper-medium__bc__seed0": {"status": "done", "train_s": 20.0, "sweep_s": 0.0},
        "hopper-medium__dt__seed1": {"status": "pending"},  # expects 100 s
        "hopper-medium__dt__seed2": {"status": "pending"},  # 3/4 trained: 25 s
        "hopper-medium__bc__seed1": {"status": "pending"},  # 20 s
        "hopper-medium__rvs__seed0": {"status": "pending"},  # none done: as the longest
    }
    run = tmp_path / "runs" / "hopper-medium__dt__seed2"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"config": {"steps": 400}}))
    (run / "metrics.csv").write_text("step,loss\n100,1\n300,1\n")
    state = SimpleNamespace(cells=cells)
    now = 1000.0
    # without a checkpoint the run trains again from step 0: its full 100 s
    assert not time_limit_fits(tmp_path, state, now + 30, clock=lambda: now)(
        SimpleNamespace(cell="hopper-medium__dt__seed2")
    )
    (run / "checkpoint.pt").write_bytes(b"")

    def fits(left):
        f = time_limit_fits(tmp_path, state, deadline=now + left, clock=lambda: now)
        return {
            n.split("__", 1)[1]
            for n, c in cells.items()
            if c["status"] != "done" and f(SimpleNamespace(cell=n))
        }

    assert fits(10) == set()
    assert fits(30) == {"dt__seed2", "bc__seed1"}
    assert fits(99) == {"dt__seed2", "bc__seed1"}
    assert fits(100) == {"dt__seed1", "dt__seed2", "bc__seed1", "rvs__seed0"}
    # a study with no done cell: nothing to go by, every cell starts
    for c in cells.values():
        c["status"] = "pending"
    assert fits(1) == {n.split("__", 1)[1] for n in cells}


def test_time_limit_advances_goes_by_the_seconds_to_a_cells_next_checkpoint(tmp_path):
    """--fill's second pick: a cell whose next checkpoint comes within the time left, at its
    estimate's seconds per step (sweeps included) times today's pace; a started cell counts
    from the steps it has trained, and its last stretch may be shorter than the interval."""
    from types import SimpleNamespace

    from dtbench.study.runner import time_limit_advances

    cells = {
        "hopper-medium__dt__seed0": {"status": "done", "train_s": 900.0, "sweep_s": 100.0},
        "hopper-medium__dt__seed1": {"status": "pending"},  # 1 s/step, 100 steps: 100 s
        "hopper-medium__dt__seed2": {"status": "pending"},  # 950 of 1000 trained: 50 s
        "hopper-medium__dt__seed3": {"status": "pending"},  # 320 trained: 80 s to step 400
    }
    for name, step in (("hopper-medium__dt__seed2", 950), ("hopper-medium__dt__seed3", 320)):
        run = tmp_path / "runs" / name
        run.mkdir(parents=True)
        (run / "run.json").write_text(json.dumps({"config": {"steps": 1000}}))
        (run / "metrics.csv").write_text(f"step,loss\n100,1\n{step},1\n")
        (run / "checkpoint.pt").write_bytes(b"")
    state = SimpleNamespace(cells=cells)
    now = 1000.0

    def advances(left):
        f = time_limit_advances(tmp_path, state, deadline=now + left, clock=lambda: now)
        return {
            n.rsplit("__", 1)[1]
            for n, c in cells.items()
            if c["status"] != "done"
            and f(SimpleNamespace(cell=n, config={"steps": 1000, "checkpoint_every": 100}))
        }

    assert advances(49) == set()
    assert advances(50) == {"seed2"}
    assert advances(80) == {"seed2", "seed3"}
    assert advances(100) == {"seed1", "seed2", "seed3"}


def test_a_time_limit_goes_by_how_fast_the_running_cells_train_today(tmp_path):
    """A machine that trains slower today than when the done cells ran (other tenants) must
    not start a cell that fits only at their pace: the running cells' recent seconds per step
    against their done twins' scale every estimate; while none has trained enough, 1."""
    from types import SimpleNamespace

    from dtbench.study.runner import time_limit_fits
    from dtbench.study.state import todays_pace

    cells = {
        "hopper-medium__dt__seed0": {"status": "done", "train_s": 400.0, "sweep_s": 0.0},
        "hopper-medium__bc__seed0": {"status": "done", "train_s": 100.0, "sweep_s": 0.0},
        "hopper-medium__dt__seed1": {"status": "running"},  # 1 s/step when done: today 2
        "hopper-medium__bc__seed1": {"status": "pending"},  # 100 s at the done cells' pace
        "hopper-medium__rvs__seed0": {"status": "running"},  # nothing done to compare with
    }
    run = tmp_path / "runs" / "hopper-medium__dt__seed1"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"config": {"steps": 400}}))
    rows = "".join(f"{s},0.5,0.1,0.5,{100 + 2.0 * s}\n" for s in range(100, 301, 100))
    (run / "metrics.csv").write_text("step,loss,lr,steps_per_s,elapsed_s\n" + rows)
    state = SimpleNamespace(cells=cells)
    now = 1000.0
    bc = SimpleNamespace(cell="hopper-medium__bc__seed1")
    assert todays_pace(tmp_path, cells, window=200) == pytest.approx(2.0)
    assert todays_pace(tmp_path, cells, window=1000) == 1.0  # rows span 200 < 500 steps
    cells["hopper-medium__dt__seed1"]["status"] = "pending"  # not training now: not counted
    assert todays_pace(tmp_path, cells) == 1.0
    assert time_limit_fits(tmp_path, state, now + 150, clock=lambda: now)(bc)
    cells["hopper-medium__dt__seed1"]["status"] = "running"
    (run / "metrics.csv").write_text(
        "step,loss,lr,steps_per_s,elapsed_s\n"
        + "".join(f"{s},0.5,0.1,0.5,{100 + 2.0 * s}\n" for s in range(100, 1001, 100))
    )
    assert todays_pace(tmp_path, cells) == pytest.approx(2.0)
    assert not time_limit_fits(tmp_path, state, now + 150, clock=lambda: now)(bc)
    assert time_limit_fits(tmp_path, state, now + 200, clock=lambda: now)(bc)
    # a faster day lets more start: 0.5 s/step against the done cell's 1
    (run / "metrics.csv").write_text(
        "step,loss,lr,steps_per_s,elapsed_s\n"
        + "".join(f"{s},0.5,0.1,2,{0.5 * s}\n" for s in range(100, 1001, 100))
    )
    assert time_limit_fits(tmp_path, state, now + 60, clock=lambda: now)(bc)
    assert not time_limit_fits(tmp_path, state, now + 40, clock=lambda: now)(bc)


def test_a_run_starts_at_the_pace_its_kind_of_machine_had_in_its_done_cells(tmp_path, monkeypatch):
    """Before any of its cells has trained long enough to measure today's pace, a run goes by
    how fast this kind of machine, in this mode, trained its done cells against their twins
    made otherwise (another CPU, or bf16 on emulated matmuls): a slow kind does not start a
    cell that fits only at pace 1; a kind not seen before goes by 1; today's pace, once
    measured, overrides it."""
    from types import SimpleNamespace

    import dtbench.study.runner as runner
    from dtbench.study.state import kind_paces

    emulated = "bf16 autocast (emulated bf16 matmuls)"
    made = {  # cell: (train_s, CPU, bf16_kernels)
        "hopper-medium__dt__seed0": (100.0, "Xeon", "native"),
        "hopper-medium__dt__seed1": (100.0, "Xeon", "native"),
        "hopper-medium__dt__seed2": (300.0, "EPYC", "native"),
        "hopper-medium__dt__seed3": (900.0, "EPYC", "emulated"),
        "walker2d-medium__dt__seed0": (50.0, "EPYC", "native"),  # no twin made otherwise
    }
    cells = {}
    for name, (train_s, cpu, kernels) in made.items():
        run = tmp_path / "runs" / name
        run.mkdir(parents=True)
        meta = {"precision": "bf16 autocast", "bf16_kernels": kernels, "machine": {"cpu": cpu}}
        (run / "run.json").write_text(json.dumps({**meta, "config": {"steps": 100}}))
        cells[name] = {"status": "done", "train_s": train_s, "sweep_s": 0.0}
    assert kind_paces(tmp_path, cells, "EPYC") == pytest.approx(
        {"bf16 autocast": 3.0, emulated: 9.0}  # 300 and 900 s against 100, 100 and the other
    )
    assert kind_paces(tmp_path, cells, "Xeon") == {"bf16 autocast": pytest.approx(100 / 600)}
    assert kind_paces(tmp_path, cells, "Graviton") == {}
    cells["hopper-medium__dt__seed4"] = {"status": "pending"}  # 200 s at the done cells' median
    job = SimpleNamespace(
        cell="hopper-medium__dt__seed4", config={"steps": 100, "checkpoint_every": 50}
    )
    state, now = SimpleNamespace(cells=cells), 1000.0
    monkeypatch.setattr(runner, "mode_here", lambda job: "bf16 autocast")

    def fits(kind, seconds):
        return runner.time_limit_fits(tmp_path, state, now + seconds, lambda: now, kind)(job)

    def advances(kind, seconds):
        return runner.time_limit_advances(tmp_path, state, now + seconds, lambda: now, kind)(job)

    assert fits("Graviton", 250) and not fits("EPYC", 250) and fits("EPYC", 650)
    assert advances("Graviton", 150) and not advances("EPYC", 150) and advances("EPYC", 350)
    monkeypatch.setattr(runner, "mode_here", lambda job: emulated)
    assert not fits("EPYC", 650) and fits("EPYC", 1850)
    # each env by this kind's pace in its own cells: walker2d 2x faster here, hopper 3x
    # slower (pooled over both, 1.75: 350 s for hopper's cell, 131 s for walker2d's)
    monkeypatch.setattr(runner, "mode_here", lambda job: "bf16 autocast")
    run = tmp_path / "runs" / "walker2d-medium__dt__seed1"
    run.mkdir()
    meta = {"precision": "bf16 autocast", "bf16_kernels": "native", "machine": {"cpu": "Xeon"}}
    (run / "run.json").write_text(json.dumps({**meta, "config": {"steps": 100}}))
    cells["walker2d-medium__dt__seed1"] = {"status": "done", "train_s": 100.0, "sweep_s": 0.0}
    cells["walker2d-medium__dt__seed2"] = {"status": "pending"}  # 75 s at its env's median
    assert kind_paces(tmp_path, cells, "EPYC") == pytest.approx(
        {"bf16 autocast": 1.75, emulated: 9.0}
    )
    assert not fits("EPYC", 590) and fits("EPYC", 610)  # hopper: 600 s, not 350
    walker = SimpleNamespace(cell="walker2d-medium__dt__seed2", config=job.config)
    at = runner.time_limit_fits(tmp_path, state, now + 40, lambda: now, "EPYC")
    assert at(walker) and not runner.time_limit_fits(
        tmp_path, state, now + 35, lambda: now, "EPYC"
    )(walker)
    # a cell trained today at its done twins' pace (0.2 s/step): today's 1 before the kind's
    cells["hopper-medium__dt__seed5"] = {"status": "running"}
    run = tmp_path / "runs" / "hopper-medium__dt__seed5"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"config": {"steps": 1000}}))
    rows = "".join(f"{s},0.5,0.1,5,{0.2 * s}\n" for s in range(100, 1001, 100))  # twins' pace
    (run / "metrics.csv").write_text("step,loss,lr,steps_per_s,elapsed_s\n" + rows)
    assert fits("EPYC", 250)


def _limit(deadline, sweep_s=0.0, step_s=None, fill=False):
    from types import SimpleNamespace

    return SimpleNamespace(deadline=deadline, sweep_s=sweep_s, step_s=step_s, fill=fill)


def test_a_cell_stops_at_a_checkpoint_only_when_its_pace_would_end_past_its_time():
    """Right after each checkpoint, the steps left at this session's seconds per step so far
    against the deadline: one second more than it has stops it; exactly enough does not, nor
    does any step that is not a checkpoint or the last one."""
    from types import SimpleNamespace

    from dtbench.study.cells import OutOfTime, stop_when_late

    now = [1000.0]
    tr = SimpleNamespace(step=20, cfg=SimpleNamespace(steps=120, checkpoint_every=10))
    late = stop_when_late(tr, _limit(1100.0), clock=lambda: now[0])  # resumed at step 20
    now[0] = 1010.0
    late(25)  # not a checkpoint: goes on whatever the clock says
    late(30)  # 1 s/step since step 20, 90 steps left: ends at 1100, just in time
    now[0] = 1020.5
    with pytest.raises(OutOfTime, match="stopped at step 40"):
        late(40)  # 1.025 s/step: 80 steps end at 1102.5
    now[0] = 5000.0
    late(120)  # the last step: training is over, nothing to stop
    assert stop_when_late(tr, _limit(1e9), clock=lambda: now[0])(40) is None


def test_a_cells_sweep_time_is_kept_back_at_its_own_pace_against_its_done_twins():
    """The sweeps' expected seconds scale with how much slower this session trains the
    cell than its done twins trained: at twice their seconds per step, twice their sweep."""
    from types import SimpleNamespace

    from dtbench.study.cells import OutOfTime, stop_when_late

    tr = SimpleNamespace(step=20, cfg=SimpleNamespace(steps=120, checkpoint_every=10))
    # 1 s/step today against the twins' 0.5: their 10 s of sweeps take 20; training ends at 1100
    stop_when_late(tr, _limit(1120.0, 10.0, 0.5), clock=iter([1000.0, 1010.0]).__next__)(30)
    with pytest.raises(OutOfTime):
        stop_when_late(tr, _limit(1119.0, 10.0, 0.5), clock=iter([1000.0, 1010.0]).__next__)(30)
    # at the twins' own pace, their 10 s
    stop_when_late(tr, _limit(1110.0, 10.0, 1.0), clock=iter([1000.0, 1010.0]).__next__)(30)
    with pytest.raises(OutOfTime):  # no twins: no pace to go by, their seconds as they are
        stop_when_late(tr, _limit(1109.0, 10.0), clock=iter([1000.0, 1010.0]).__next__)(30)


def test_with_fill_a_late_cell_trains_on_to_its_last_checkpoint_before_the_limit():
    """--fill: a cell that cannot finish goes on while its next checkpoint falls within the
    limit, and stops at the last such one; the stretch that ends training must still fit
    with its sweeps, or a finished cell's sweeps would run past the limit."""
    from types import SimpleNamespace

    from dtbench.study.cells import OutOfTime, stop_when_late

    now = [1000.0]
    tr = SimpleNamespace(step=20, cfg=SimpleNamespace(steps=120, checkpoint_every=10))
    late = stop_when_late(tr, _limit(1050.0, fill=True), clock=lambda: now[0])
    for step in (30, 40, 50, 60):  # 1 s/step: each next checkpoint by 1050
        now[0] = 1000.0 + step - 20
        late(step)
    now[0] = 1050.0
    with pytest.raises(OutOfTime, match="stopped at step 70"):
        late(70)  # step 80 would come at 1060
    with pytest.raises(OutOfTime, match="stopped at step 30"):  # the same without --fill
        stop_when_late(tr, _limit(1050.0), clock=iter([1000.0, 1010.0]).__next__)(30)
    # at step 110 of 120 the next checkpoint is the end: training ends at 1020, its 10 s of
    # sweeps at 1030, past 1025: it stops although the checkpoint itself would fit
    tr = SimpleNamespace(step=100, cfg=SimpleNamespace(steps=120, checkpoint_every=10))
    with pytest.raises(OutOfTime, match="stopped at step 110"):
        stop_when_late(
            tr, _limit(1025.0, 10.0, 1.0, fill=True), clock=iter([1000.0, 1010.0]).__next__
        )(110)
    stop_when_late(tr, _limit(1030.0, 10.0, 1.0, fill=True), clock=iter([1000.0, 1010.0]).__next__)(
        110
    )


def test_a_cell_stopped_by_the_time_limit_is_pending_and_resumes_exactly(tmp_path):
    """A cell whose training would end past its deadline stops at its first checkpoint,
    pending (not failed), with the checkpoint to resume from and no sweep; run again it
    resumes there and ends as the same cell trained at once."""
    from dataclasses import replace

    from dtbench.study.cells import run_cell
    from dtbench.study.runner import cell_job, dataset_path, prepare_datasets

    study = load_study(str(tiny(tmp_path)))
    out = tmp_path / "out"
    prepare_datasets(study, out)
    c = study.cells[0]
    job = cell_job(study, c, dataset_path(out, c.dataset), out / "runs" / c.name)
    stopped = run_cell(replace(job, deadline=time.time()))  # no time left at all
    assert stopped["status"] == "pending" and stopped["stopped_at"] == 20, stopped
    run = Path(job.run)
    assert (run / "checkpoint.pt").is_file() and not (run / "sweep").exists()
    assert json.loads((run / "run.json").read_text())["status"] == "running"
    done = run_cell(replace(job, deadline=time.time() + 3600))  # an hour: no stop
    assert done["status"] == "done" and done["resumed"] == "resumed at step 20", done
    once = run_cell(replace(job, run=str(tmp_path / "once")))  # no time limit
    assert once["status"] == "done" and once["resumed"] == "trained from scratch"
    loss = [pd.read_csv(Path(r) / "metrics.csv")["loss"].tolist() for r in (run, tmp_path / "once")]
    assert loss[0] == loss[1] and len(loss[0]) == 2
    assert sweeps(out)[c.name].equals(pd.read_csv(tmp_path / "once" / "sweep" / "sweep.csv"))


def test_a_time_limit_keeps_back_each_cells_sweep_time_and_counts_stopped_cells_pace(
    tmp_path, monkeypatch
):
    """Each job carries the deadline and its configuration's median sweep seconds; a
    cell this run stopped counts in today's pace as a running one does, and the next run
    forgets the stop."""
    import dtbench.study.runner as runner
    from dtbench.study.state import StateFile, step_estimate, sweep_estimate, todays_pace

    cells = {
        "hopper-medium__dt__seed0": {"status": "done", "train_s": 400.0, "sweep_s": 30.0},
        "hopper-medium__dt__seed1": {"status": "done", "train_s": 400.0, "sweep_s": 50.0},
        "walker2d-medium__dt__seed0": {"status": "done", "train_s": 400.0, "sweep_s": 99.0},
        "hopper-medium__dt__seed2": {"status": "pending", "stopped_at": 1000},
        "hopper-medium__bc__seed0": {"status": "pending"},
    }
    assert sweep_estimate(cells, "hopper-medium__dt__seed2") == pytest.approx(40.0)
    assert sweep_estimate(cells, "hopper-medium__bc__seed0") == 0.0
    assert step_estimate(cells, "hopper-medium__dt__seed2", 400) == pytest.approx(1.0)
    assert step_estimate(cells, "hopper-medium__bc__seed0", 400) is None
    run = tmp_path / "runs" / "hopper-medium__dt__seed2"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"config": {"steps": 400}}))
    (run / "metrics.csv").write_text(
        "step,loss,lr,steps_per_s,elapsed_s\n"
        + "".join(f"{s},0.5,0.1,0.5,{3.0 * s}\n" for s in range(100, 1001, 100))
    )
    assert todays_pace(tmp_path, cells) == pytest.approx(3.0)  # 3 s/step against 1
    del cells["hopper-medium__dt__seed2"]["stopped_at"]
    assert todays_pace(tmp_path, cells) == 1.0  # a pending cell that did not train today

    seen = []
    monkeypatch.setattr(runner, "local_executor", lambda jobs, *a: seen.extend(jobs) or [])
    study = load_study(str(tiny(tmp_path)))
    out = tmp_path / "out"
    run_study(study, out, workers=1, deadline=12345.0)
    # no done cell: no sweep time nor pace to go by
    assert {(j.deadline, j.sweep_s, j.step_s, j.fill) for j in seen} == {
        (12345.0, 0.0, None, False)
    }
    state = json.loads((out / "study.json").read_text())
    name = study.cells[0].name
    state["cells"][name].update(status="pending", stopped_at=20)
    (out / "study.json").write_text(json.dumps(state))
    assert "stopped_at" not in StateFile(out, study).cells[name]


@pytest.mark.slow
def test_a_study_says_which_cells_its_time_limit_stopped_and_resumes_them(
    cli, tmp_path, monkeypatch
):
    import dtbench.study.runner as runner

    monkeypatch.setattr(runner, "sweep_estimate", lambda cells, name: 1e6)  # no time to train
    out, study = tmp_path / "out", tiny(tmp_path)
    r = cli("study", study, "--out", out, "--workers", 1, "--time-limit", "1h", "--no-report")
    assert r.code == 0, r.err
    assert "0 cells not started, 2 stopped at a checkpoint" in r.err and "0/2 cells done" in r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert {c["status"] for c in state.values()} == {"pending"}
    assert {c["stopped_at"] for c in state.values()} == {20}
    r = cli("study", study, "--out", out, "--workers", 1, "--no-report")
    assert r.code == 0 and "2/2 cells done" in r.err, r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert {c["resumed"] for c in state.values()} == {"resumed at step 20"}
    assert not any("stopped_at" in c for c in state.values())


def test_with_fill_a_begun_cell_that_advances_goes_before_a_new_one_that_fits(tmp_path):
    from types import SimpleNamespace

    from dtbench.study.runner import begun_first

    begun, new = tmp_path / "begun", tmp_path / "new"
    begun.mkdir()
    (begun / "run.json").write_text("{}")
    pick = begun_first(fits=lambda job: job.fits, advances=lambda job: job.advances)

    def job(run, fits, advances):
        return SimpleNamespace(run=str(run), fits=fits, advances=advances)

    assert pick(job(begun, False, True))  # begun, gets to a checkpoint: before new cells
    assert not pick(job(begun, False, False))  # no checkpoint in the time left
    assert not pick(job(new, False, True))  # a new cell only where it finishes
    assert pick(job(new, True, False)) and pick(job(begun, True, False))


def test_fill_without_a_time_limit_is_a_one_line_error(cli, tmp_path):
    out = tmp_path / "out"
    r = cli("study", tiny(tmp_path), "--out", out, "--workers", 1, "--fill")
    assert r.code == 2 and "--fill goes with --time-limit" in r.err and not out.exists()


def test_an_env_without_a_configuration_goes_by_how_slow_it_ran_the_others(tmp_path):
    """A configuration not yet done in an env is costed from the other envs' cells times
    how much longer that env took for the configurations done in both: a slower machine
    kind must not be costed at the faster one's rate (it would start cells that overrun)."""
    from dtbench.study.state import cell_estimates

    cells = {
        "hopper-medium__dt__seed0": {"status": "done", "train_s": 90.0, "sweep_s": 10.0},
        "hopper-medium__ddt__seed0": {"status": "done", "train_s": 60.0, "sweep_s": 0.0},
        "hopper-medium__bc__seed0": {"status": "done", "train_s": 20.0, "sweep_s": 0.0},
        "walker2d-medium__dt__seed0": {"status": "done", "train_s": 300.0, "sweep_s": 0.0},
        "walker2d-medium__ddt__seed0": {"status": "done", "train_s": 180.0, "sweep_s": 0.0},
        "walker2d-medium__bc__seed0": {"status": "pending"},  # 20 s × median(3, 3) = 60 s
        "walker2d-medium__dt__seed1": {"status": "pending"},  # its own env's 300 s
        "halfcheetah-medium__rvs__seed0": {"status": "done", "train_s": 5.0},
        "halfcheetah-medium__bc__seed0": {"status": "pending"},  # nothing in common: 20 s
        "hopper-medium__rvs__seed1": {"status": "pending"},  # 5 s × 1/3 (dt, ddt vs walker2d)
        "hopper-medium__edt__seed0": {"status": "pending"},  # none done anywhere
    }
    got = cell_estimates(tmp_path, cells, trained={})
    assert got == {
        "walker2d-medium__bc__seed0": pytest.approx(60.0),
        "walker2d-medium__dt__seed1": pytest.approx(300.0),
        "halfcheetah-medium__bc__seed0": pytest.approx(20.0),
        "hopper-medium__rvs__seed1": pytest.approx(5.0 / 3),
        "hopper-medium__edt__seed0": None,
    }


@pytest.mark.slow
def test_a_time_limit_leaves_the_cells_that_do_not_fit_pending(cli, tmp_path):
    out = tmp_path / "out"
    study = tiny(tmp_path)
    assert cli("study", study, "--out", out, "--workers", 1).code == 0
    for p in out.glob("runs/*/sweep/sweep.json"):  # as if each cell had taken an hour
        doc = json.loads(p.read_text())
        doc["protocol"]["wall_s"] = 3600.0
        p.write_text(json.dumps(doc))
    doc = json.loads((out / "study.json").read_text())  # and study.json had recorded it
    for c in doc["cells"].values():
        c["sweep_s"] = 3600.0
    (out / "study.json").write_text(json.dumps(doc))
    more = tmp_path / "more.toml"
    more.write_text(study.read_text().replace("seeds = [0]", "seeds = [0, 1]"))
    shutil.rmtree(out / "report")
    r = cli("study", more, "--out", out, "--workers", 1, "--time-limit", "59m", "--no-report")
    assert r.code == 0, r.err
    assert "2 cells not started" in r.err and "2/4 cells done" in r.err
    state = json.loads((out / "study.json").read_text())["cells"]
    assert {k: c["status"] for k, c in state.items() if "seed1" in k} == {
        "hopper-random__dt__seed1": "pending",
        "hopper-random__ddt__seed1": "pending",
    }
    assert not (out / "runs" / "hopper-random__dt__seed1").exists()
    assert not (out / "report").exists() and "report:" not in r.err  # --no-report
    # Each seed1 cell's sweeps are costed at the hour its twin's took, times this run's
    # training pace over the twin's: the pace of a tiny run is noise (2-3x on a busy
    # machine), so the limit that lets both cells finish leaves room for it.
    r = cli("study", more, "--out", out, "--workers", 1, "--time-limit", "24h")
    assert r.code == 0 and "not started" not in r.err, r.err
    assert (out / "report" / "report.md").is_file()
    assert all(
        c["status"] == "done"
        for c in json.loads((out / "study.json").read_text())["cells"].values()
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--time-limit", "90"], "give a duration"),
        (["--time-limit", "soon"], "give a duration"),
        (["--time-limit", "0m"], "more than zero"),
        (["--time-limit", "2h", "--executor", "ray"], "local executor only"),
    ],
)
def test_bad_time_limits_are_refused(cli, tmp_path, args, message):
    r = cli("study", tiny(tmp_path), "--out", tmp_path / "out", *args)
    assert r.code == 2 and message in r.err, r.err
    assert not (tmp_path / "out").exists()


def test_parse_duration():
    from dtbench.cli.study import parse_duration

    assert parse_duration("2h") == 7200 and parse_duration("90m") == 5400
    assert parse_duration("1h30m") == 5400 and parse_duration("1.5h") == 5400
    assert parse_duration("45s") == 45


def test_a_study_collects_medium_expert_on_its_fresh_medium(tmp_path, monkeypatch):
    """At the default budgets medium-expert's first half is the medium dataset: the study
    collects medium first and does not roll that half out again."""
    import dtbench.behavior.levels as levels
    from dtbench.data.format import load
    from dtbench.study.runner import prepare_datasets

    sizes = {"medium": 300, "medium-expert": 600, "medium-replay": None}
    monkeypatch.setattr(levels, "DEFAULT_TRANSITIONS", sizes)
    calls = []
    real = levels.rollout_transitions
    monkeypatch.setattr(
        levels, "rollout_transitions", lambda *a, **k: calls.append(a[3]) or real(*a, **k)
    )
    p = tmp_path / "s.toml"
    p.write_text("[grid]\nenvs=['hopper']\nlevels=['medium-expert', 'medium']\nmodels=['bc']\n")
    paths = prepare_datasets(load_study(str(p)), tmp_path / "out")
    assert calls == [0, 1]  # medium (seed 0), then only medium-expert's expert half
    m, me = load(paths["hopper-medium"]), load(paths["hopper-medium-expert"])
    assert me.num_transitions == 600 and me.attrs["medium_transitions"] == 300
    for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
        assert (getattr(me, key)[:300] == getattr(m, key)).all()


def _medium_study(cli, tmp_path, seed=0):
    """A hopper-medium study with one of its two cells left, done on data collected with
    `seed` in place of the study's (another machine's data, as far as any kernels here go,
    when it is not 0), whose study.json does not say which kernels made them (as a study's
    before it recorded them)."""
    import dtbench.behavior.levels as levels

    toml = tmp_path / "medium.toml"
    toml.write_text(tiny(tmp_path).read_text().replace('["random"]', '["medium"]'))
    out = tmp_path / "out"
    collect = levels.build_dataset
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(levels, "build_dataset", lambda *a, **kw: collect(*a, **{**kw, "seed": seed}))
        assert cli("study", toml, "--out", out, "--workers", 1, "--no-report").code == 0
    shutil.rmtree(out / "runs" / "hopper-medium__ddt__seed0")  # a cell left to train
    (out / "datasets" / "hopper-medium.hdf5").unlink()  # a fresh machine
    doc = json.loads((out / "study.json").read_text())
    assert doc["datasets"]["hopper-medium"].pop("blas_core") == _openblas()
    (out / "study.json").write_text(json.dumps(doc))
    return toml, out


def _openblas() -> str | None:
    from dtbench.behavior.kernels import blas_core

    return blas_core()


needs_openblas = pytest.mark.skipif(_openblas() is None, reason="numpy is not built on OpenBLAS")


def _elsewhere(mp, here):
    """This process as a machine whose OpenBLAS picks other kernels ("Elsewhere") than
    `here`, which it can run pinned: its own collections are other data than here's."""
    import dtbench.behavior.kernels as kernels
    import dtbench.behavior.levels as levels
    import dtbench.study.runner as runner

    collect = levels.build_dataset
    mp.setattr(kernels, "blas_core", lambda: "Elsewhere")
    mp.setattr(levels, "blas_core", lambda: "Elsewhere")
    mp.setattr(runner, "blas_core", lambda: "Elsewhere")
    mp.setattr(runner, "runnable", lambda: [here])
    mp.setattr(levels, "build_dataset", lambda *a, seed, **kw: collect(*a, seed=seed + 7, **kw))


@needs_openblas
def test_a_refused_collection_is_made_again_on_the_kernels_that_made_its_cells(cli, tmp_path):
    """A machine whose OpenBLAS picks other kernels than the one that made the cells' data
    collects other data; the study collects again on each other kernels it can run, keeps
    the collection that is the cells' data, records its kernels, and on a fresh machine of
    that kind collects on them at once."""
    import dtbench.behavior.levels as levels
    import dtbench.study.runner as runner
    from dtbench.behavior.kernels import blas_core
    from dtbench.study.consistency import machine_kind

    here = blas_core()
    toml, out = _medium_study(cli, tmp_path)
    doc = json.loads((out / "study.json").read_text())  # as a study refused here before
    doc["datasets"]["hopper-medium"]["refused_on"] = {machine_kind(): "content:other", "X": "y"}
    (out / "study.json").write_text(json.dumps(doc))
    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report")
    assert r.code == 0, r.err
    assert f"collecting hopper-medium on OpenBLAS's {here} kernels" in r.err, r.err
    doc = json.loads((out / "study.json").read_text())
    assert doc["cells"]["hopper-medium__ddt__seed0"]["status"] == "done"
    assert doc["datasets"]["hopper-medium"]["blas_core"] == here  # tried first from now on
    assert doc["datasets"]["hopper-medium"]["refused_on"] == {"X": "y"}  # not here any more
    shutil.rmtree(out / "runs" / "hopper-medium__ddt__seed0")
    (out / "datasets" / "hopper-medium.hdf5").unlink()

    def no_collection(*a, **kw):
        raise AssertionError("collected on kernels that do not make the cells' data")

    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        mp.setattr(levels, "build_dataset", no_collection)
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report")
    assert r.code == 0, r.err
    assert r.err.count("collecting hopper-medium on OpenBLAS's") == 1, r.err
    # kernels OpenBLAS does not take are passed over, said so, and the study goes on
    shutil.rmtree(out / "runs" / "hopper-medium__ddt__seed0")
    (out / "datasets" / "hopper-medium.hdf5").unlink()
    doc = json.loads((out / "study.json").read_text())
    del doc["datasets"]["hopper-medium"]["blas_core"]
    (out / "study.json").write_text(json.dumps(doc))
    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        mp.setattr(runner, "runnable", lambda: ["NoSuchCore", here])
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report")
    assert r.code == 0 and "on OpenBLAS NoSuchCore kernels: OpenBLAS runs" in r.err, r.err
    # a processor that cannot run those kernels is told at once, without collecting
    shutil.rmtree(out / "runs" / "hopper-medium__ddt__seed0")
    (out / "datasets" / "hopper-medium.hdf5").unlink()
    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        mp.setattr(runner, "runnable", lambda: [])
        mp.setattr(levels, "build_dataset", no_collection)
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report")
        assert r.code == 2 and f"OpenBLAS's {here} kernels, which this processor" in r.err, r.err
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report", "--skip-refused")
    assert r.code == 0 and "skipped hopper-medium: " in r.err, r.err
    assert not (out / "runs" / "hopper-medium__ddt__seed0").exists()


@needs_openblas
def test_data_no_kernels_here_reproduce_are_refused_after_trying_each(cli, tmp_path):
    """Cells whose data no kernels this machine runs collect (data of another seed here):
    each is tried, the refusal names them, `--skip-refused` records them under this kind of
    machine and a later run of that kind skips the dataset without collecting it."""
    import dtbench.behavior.kernels as kernels
    from dtbench.behavior.kernels import blas_core
    from dtbench.study.consistency import machine_kind

    here = blas_core()
    toml, out = _medium_study(cli, tmp_path, seed=3)
    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report")
    assert r.code == 2, r.err
    assert "is not the hopper-medium data" in r.err
    assert f"(collected on OpenBLAS's Elsewhere, {here} kernels)" in r.err, r.err
    (out / "datasets" / "hopper-medium.hdf5").unlink()  # a fresh machine of the same kind
    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report", "--skip-refused")
    assert r.code == 0 and "skipped hopper-medium: " in r.err, r.err
    doc = json.loads((out / "study.json").read_text())
    refused = doc["datasets"]["hopper-medium"]["refused_on"][machine_kind()]
    assert refused["kernels"] == ["Elsewhere", here]
    assert doc["cells"]["hopper-medium__ddt__seed0"]["status"] == "pending"

    def no_collection(*a, **kw):
        raise AssertionError("collected a dataset refused before on every kernel here")

    with pytest.MonkeyPatch.context() as mp:
        _elsewhere(mp, here)
        mp.setattr(kernels, "collect_with", no_collection)
        mp.setattr("dtbench.behavior.levels.build_dataset", no_collection)
        r = cli("study", toml, "--out", out, "--workers", 1, "--no-report", "--skip-refused")
    assert r.code == 0 and "was refused before" in r.err, r.err
