"""Run a study: build its datasets, train and sweep every cell, write the report.

    OUT/study.toml        the study file as run
    OUT/datasets/ENV-LEVEL.hdf5
    OUT/runs/CELL/        each cell's run directory, with its sweep in CELL/sweep/
    OUT/study.json        each cell's state (done / failed with its error), updated live
    OUT/report/           the report of the whole study

Restarting a study skips finished cells, resumes interrupted training from its checkpoint
(exactly, so the results equal an uninterrupted study's) and redoes missing sweeps.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dtbench.errors import UserError
from dtbench.provenance import utc_now
from dtbench.study.spec import Cell, Study

STATE = "study.json"


def prepare_datasets(
    study: Study, out: Path, progress=None, envs: set[str] | None = None, state=None
) -> dict[str, Path]:
    """Collect each (env, level) dataset once; reuse a valid file made with the same seed
    and size. `envs` limits it to those envs; `state` records each collection's wall time."""
    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import load, save
    from dtbench.envs import get_env

    paths = {}
    for env_name, level in study.datasets:
        if envs is not None and env_name not in envs:
            continue
        path = out / "datasets" / f"{env_name}-{level}.hdf5"
        if path.exists():
            try:
                t = load(path)
                same = t.attrs.get("seed") == study.data_seed and (
                    study.transitions is None or t.num_transitions == study.transitions
                )
            except UserError:
                same = False
            if not same:
                path.unlink()
        if not path.exists():
            t0 = time.perf_counter()
            t = build_dataset(
                get_env(env_name), level, study.transitions, seed=study.data_seed, progress=progress
            )
            save(t, path)
            if state is not None:
                state.dataset(
                    f"{env_name}-{level}",
                    transitions=t.num_transitions,
                    collect_s=round(time.perf_counter() - t0, 1),
                    collected_at=utc_now(),
                )
        paths[f"{env_name}-{level}"] = path
    return paths


def cell_job(study: Study, cell: Cell, dataset: Path, run: Path) -> dict[str, Any]:
    """Everything a worker needs to run one cell, as plain data (it crosses processes)."""
    from dtbench.envs import get_env
    from dtbench.train.config import resolve_config

    env = get_env(cell.env)
    kv: dict[str, Any] = {
        **study.overrides,
        **dict(cell.variant),
        "seed": cell.seed,
        "threads": study.threads_per_cell,
    }
    if cell.context is not None:
        kv["context"] = cell.context
    if study.steps is not None:
        kv["steps"] = study.steps
    cfg = resolve_config(study.preset, cell.model, env.obs_dim, env.act_dim, kv)
    return {
        "cell": cell.name,
        "run": str(run),
        "dataset": str(dataset),
        "config": cfg.to_dict(),
        "targets": study.targets,
        "episodes": study.episodes,
        "max_steps": study.max_steps,
        "threads": study.threads_per_cell,
    }


def _train_s(run: Path) -> float:
    """Training seconds of a run over all its sessions (not this session's wall time, which
    is near 0 for a run trained before and short for one resumed near its end)."""
    from dtbench.train.rundir import read_metrics, training_seconds

    return round(training_seconds(read_metrics(run)), 1)


def finished_cell(job: dict[str, Any]) -> dict[str, Any] | None:
    """The cell's "done" state when its run is trained (with the cell's config) and swept;
    None when there is work left. Cheap: reads run.json only, no weights."""
    from dtbench.train.config import TrainConfig
    from dtbench.train.rundir import WEIGHTS, read_run

    run = Path(job["run"])
    if not ((run / "sweep" / "sweep.json").is_file() and (run / WEIGHTS).is_file()):
        return None
    try:
        meta = read_run(run)
    except UserError:
        return None
    if meta.get("status") != "finished" or TrainConfig.from_dict(meta["config"]) != (
        TrainConfig.from_dict(job["config"])
    ):
        return None
    done = {"status": "done", "resumed": "nothing to do", "train_s": _train_s(run)}
    try:  # the sweep's own wall time: a study stopped before it recorded it still shows it
        wall = json.loads((run / "sweep" / "sweep.json").read_text())["protocol"]["wall_s"]
        done["sweep_s"] = round(float(wall), 1)
    except (ValueError, KeyError, TypeError):
        pass
    return done


def run_cell(job: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume) and sweep one cell. Never raises: failures come back as data."""
    import torch

    from dtbench.evaluate.sweep import run_sweep, write_sweep
    from dtbench.train.config import TrainConfig
    from dtbench.train.rundir import WEIGHTS, read_run
    from dtbench.train.trainer import resume_run, start_run

    t0 = time.perf_counter()
    run = Path(job["run"])
    try:
        torch.set_num_threads(job["threads"])
        cfg = TrainConfig.from_dict(job["config"])
        done = finished_cell(job)
        if done is not None:
            return {**done, "wall_s": time.perf_counter() - t0}
        if (run / "run.json").is_file():
            meta = read_run(run)
            if TrainConfig.from_dict(meta["config"]) != cfg:
                raise UserError(f"{run} holds a run with another config than the study's cell")
            if meta.get("status") == "finished" and (run / WEIGHTS).is_file():
                tr = None  # trained: only the sweep is missing
            else:
                tr, _ = resume_run(run, Path(job["dataset"]))
                how = f"resumed at step {tr.step}"
        else:
            if run.exists():
                shutil.rmtree(run)  # a directory without run.json holds nothing to resume
            tr, _ = start_run(Path(job["dataset"]), cfg, run)
            how = "trained from scratch"
        if tr is not None:
            tr.finish(tr.train())
        else:
            how = "trained before"
        t1 = time.perf_counter()
        s = run_sweep(run, job["targets"], job["episodes"], max_steps=job["max_steps"])
        write_sweep(s, run / "sweep", force=True)
        t2 = time.perf_counter()
        return {
            "status": "done",
            "resumed": how,
            "wall_s": t2 - t0,
            "train_s": _train_s(run),
            "sweep_s": round(t2 - t1, 1),
        }
    except UserError as e:
        return {"status": "failed", "error": str(e), "wall_s": time.perf_counter() - t0}
    except Exception as e:  # a bug in a cell must not stop the other cells
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        return {"status": "failed", "error": tb, "wall_s": time.perf_counter() - t0}


class StateFile:
    """study.json. The cells to run now start as pending; the others keep their state."""

    def __init__(self, out: Path, study: Study, now: set[str] | None = None) -> None:
        self.path = out / STATE
        doc = json.loads(self.path.read_text()) if self.path.exists() else {}
        old = doc.get("cells", {})
        self.datasets: dict[str, dict] = doc.get("datasets", {})
        self.cells: dict[str, dict] = {}
        for c in study.cells:
            before = old.get(c.name, {})
            if now is None or c.name in now:
                before = {k: v for k, v in before.items() if k != "status"}
            self.cells[c.name] = {"status": "pending", **before}
        self.study = study
        self.write()

    def update(self, name: str, **kw) -> None:
        self.cells[name].update(kw, updated_at=utc_now())
        self.write()

    def dataset(self, key: str, **kw) -> None:
        self.datasets[key] = kw
        self.write()

    def write(self) -> None:
        tmp = self.path.with_name(f".{STATE}.tmp-{os.getpid()}")
        tmp.write_text(
            json.dumps(
                {
                    "name": self.study.name,
                    "source": self.study.source,
                    "datasets": self.datasets,
                    "cells": self.cells,
                },
                indent=2,
            )
            + "\n"
        )
        os.replace(tmp, self.path)


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: a worker whose study process died (killed, stopped) exits too,
    instead of idling forever on its queue."""
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def local_executor(
    jobs: list[dict], threads: int, on_event: Callable, workers: int | None = None
) -> None:
    """Cells in parallel processes: `workers` at once, by default as many as the cores
    allow at `threads` each."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool
    from multiprocessing import get_context

    if not jobs:
        return
    if workers is None:
        workers = (os.cpu_count() or 1) // threads
    workers = max(1, min(len(jobs), workers))
    if workers == 1:
        for job in jobs:
            on_event(job["cell"], {"status": "running"})
            on_event(job["cell"], run_cell(job))
        return
    ctx = get_context("spawn")
    started = ctx.Queue()  # workers put a cell's name here when they begin it
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(), started)
    )
    try:
        futures = {}
        for job in jobs:
            futures[pool.submit(_announced, run_cell, job)] = job["cell"]
            on_event(job["cell"], {"status": "queued"})
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            _drain(started, futures, on_event)
            for f in finished:
                try:
                    result = f.result()
                except BrokenProcessPool:  # a worker died (killed, out of memory): pool gone
                    result = {
                        "status": "failed",
                        "error": "its worker process died before the "
                        "cell finished; run the study again to retry it",
                    }
                on_event(futures[f], result)
    except BaseException:
        # SIGTERM (SystemExit) or Ctrl-C: stop now. Leaving the pool's `with` would wait for
        # the running cells to finish, and run every queued one, before the study exits.
        # The workers die like a killed study's: their cells resume from the last checkpoint.
        for proc in list((pool._processes or {}).values()):  # the pool has no public way
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    started.close()


_STARTED = None  # in a worker: the queue that tells the study process a cell has begun


def _init_worker(parent: int, started) -> None:
    global _STARTED
    _STARTED = started
    _exit_with_parent(parent)


def _announced(fn: Callable, job: dict[str, Any]) -> dict[str, Any]:
    """Runs in a worker: say the cell has begun, then run it (`fn` is run_cell, passed in
    so that tests can replace it)."""
    if _STARTED is not None:
        _STARTED.put(job["cell"])
    return fn(job)


def _drain(started, futures: dict, on_event: Callable) -> None:
    """Mark running the cells workers have begun (and not yet finished) since the last look."""
    import queue

    running = {name for f, name in futures.items() if not f.done()}
    while True:
        try:
            name = started.get_nowait()
        except queue.Empty:
            return
        if name in running:
            on_event(name, {"status": "running"})


def ray_executor(
    jobs: list[dict], threads: int, on_event: Callable, address: str | None = None
) -> None:
    """Cells as Ray tasks, each asking for `threads` CPUs. The study directory must be
    visible to the workers (one machine, or a shared filesystem)."""
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray needs Ray: pip install 'dtbench[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(
            address=address, include_dashboard=False, log_to_driver=False, configure_logging=False
        )
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(run_cell)
        refs = {task.remote(job): job["cell"] for job in jobs}
        for name in refs.values():
            on_event(name, {"status": "queued"})
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                on_event(refs[ref], ray.get(ref))
    finally:
        if started_here:
            ray.shutdown()


LOCK = ".study.lock"


def _lock(out: Path):
    """An exclusive lock on the study directory: two studies writing the same cells and
    study.json would corrupt both. The OS drops it when the process dies, even by SIGKILL."""
    import fcntl

    f = open(out / LOCK, "a+")  # noqa: SIM115 (held open for the whole study)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        who = f.read().strip() or "another process"
        f.close()
        raise UserError(
            f"{out} is in use by another study ({who}); wait for it or stop it"
        ) from None
    f.seek(0)
    f.truncate()
    f.write(f"pid {os.getpid()}, started {utc_now()}")
    f.flush()
    return f


def lock_holder(out: Path) -> str | None:
    """Who holds the study directory's lock ("pid N, started T"), or None when no study runs."""
    import fcntl

    path = out / LOCK
    if not path.is_file():
        return None
    with open(path) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return f.read().strip() or "another process"
    return None


def study_status(out: Path) -> dict[str, Any]:
    """A study directory's state as study.json has it, with totals and whether a study
    process runs there now (a dead run's running/queued cells will resume when started)."""
    path = out / STATE
    if not path.is_file():
        raise UserError(f"no study in {out} (it has no {STATE})")
    doc = json.loads(path.read_text())
    cells = doc.get("cells", {})
    for name, c in cells.items():  # a cell the pool is on shows as queued: read its run
        metrics = out / "runs" / name / "metrics.csv"
        if c.get("status") == "done" and metrics.is_file():  # study.json before 2026-12-13
            c["train_s"] = _train_s(out / "runs" / name)  # held one session's time
        if c.get("status") != "done" and metrics.is_file():
            lines = metrics.read_text().strip().splitlines()
            if len(lines) > 1:
                c["resumed"] = f"trained to step {lines[-1].split(',')[0]}"
    counts: dict[str, int] = {}
    for c in cells.values():
        counts[c.get("status", "pending")] = counts.get(c.get("status", "pending"), 0) + 1
    done = [c for c in cells.values() if c.get("status") == "done"]
    return {
        "name": doc.get("name"),
        "running": lock_holder(out),
        "counts": counts,
        "cells": cells,
        "datasets": doc.get("datasets", {}),
        "train_s": sum(c.get("train_s", 0.0) for c in done),
        "sweep_s": sum(c.get("sweep_s", 0.0) for c in done),
    }


def select_cells(study: Study, envs: list[str] | None) -> list[Cell]:
    """The cells to run now, seed-major: every configuration's first seed before any second
    one, so that a study stopped part-way has the whole grid at fewer seeds. `envs` limits
    the run to those envs (the others stay pending in study.json)."""
    from dtbench.envs import get_env

    chosen = study.cells
    if envs:
        names = {get_env(e).name for e in envs}
        missing = names - {c.env for c in study.cells}
        if missing:
            raise UserError(
                f"--env {', '.join(sorted(missing))}: not in study {study.name} "
                f"(its envs: {', '.join(dict.fromkeys(c.env for c in study.cells))})"
            )
        chosen = [c for c in study.cells if c.env in names]
    seeds = list(dict.fromkeys(c.seed for c in study.cells))
    return sorted(chosen, key=lambda c: seeds.index(c.seed))


def run_study(
    study: Study,
    out: Path,
    executor: str = "local",
    address: str | None = None,
    live=None,
    envs: list[str] | None = None,
    workers: int | None = None,
) -> dict[str, dict]:
    """The study's cells (those of `envs` only, when given); returns every cell's state."""
    out = Path(out)
    chosen = select_cells(study, envs)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    lock = _lock(out)  # another study on this directory is refused
    try:
        return _run_locked(study, out, chosen, executor, address, live, workers)
    finally:
        lock.close()


def _run_locked(study, out, chosen, executor, address, live, workers) -> dict[str, dict]:
    if Path(study.source).resolve() != (out / "study.toml").resolve():
        shutil.copyfile(study.source, out / "study.toml")
    state = StateFile(out, study, now={c.name for c in chosen})
    datasets = prepare_datasets(study, out, envs={c.env for c in chosen}, state=state)

    def on_event(name: str, info: dict) -> None:
        state.update(name, **info)
        if live is not None:
            live(state.cells)

    jobs = []
    for c in chosen:
        try:
            jobs.append(cell_job(study, c, datasets[c.dataset], out / "runs" / c.name))
        except UserError as e:  # a cell whose config is invalid fails alone
            on_event(c.name, {"status": "failed", "error": str(e)})
    if live is not None:
        live(state.cells)  # the state the study starts from
    jobs = order_jobs(jobs, lambda name, info: state.update(name, **info))
    if live is not None:
        live(state.cells)  # the cells found done, at once
    if executor == "local":
        local_executor(jobs, study.threads_per_cell, on_event, workers)
    elif executor == "ray":
        ray_executor(jobs, study.threads_per_cell, on_event, address)
    else:
        raise UserError(f"unknown executor '{executor}': local or ray")
    return state.cells


def order_jobs(jobs: list[dict], on_event: Callable) -> list[dict]:
    """The jobs left to run. Cells already trained and swept are recorded done here, not
    queued behind hours of other cells; cells a stopped study had begun (their run folder
    holds a run.json: training to resume or a sweep to redo) go first, so that work begun is
    finished before new work starts. Otherwise the seed-major order of `select_cells` stands."""
    todo = []
    for job in jobs:
        done = finished_cell(job)
        if done is not None:
            on_event(job["cell"], done)
        else:
            todo.append(job)
    return sorted(todo, key=lambda j: not (Path(j["run"]) / "run.json").is_file())  # stable


def write_study_report(study: Study, out: Path) -> Path | None:
    from dtbench.report import build, write_report

    try:
        r = build([out / "runs"], n_boot=study.bootstrap)
    except UserError:
        return None  # no cell finished: nothing to report
    return write_report(r, out / "report", force=True)
