"""One cell of a study: its job (what a worker is given), whether it is done, and running it."""

from __future__ import annotations

import json
import shutil
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dtbench.errors import UserError
from dtbench.study.spec import Cell, Study, cell_config


@dataclass(frozen=True)
class Job:
    """Everything a worker needs to run one cell (it crosses processes: plain data)."""

    cell: str
    env: str
    run: str
    dataset: str
    config: dict[str, Any]  # the resolved TrainConfig, as a dict
    targets: str | None
    episodes: int
    max_steps: int | None
    threads: int
    # with a study's time limit: its end (a time.time()); the median sweep seconds and
    # training seconds per step of the done cells of the cell's configuration in its env
    # (what its sweeps will take, scaled by how fast this session trains it); and `fill`:
    # checkpoints outlive the run, so a cell that cannot finish trains on to its last
    # checkpoint before the limit (`stop_when_late`)
    deadline: float | None = None
    sweep_s: float = 0.0
    step_s: float | None = None
    fill: bool = False
    # with a study's --bf16: the precision setting this session trains and sweeps in, in
    # place of the config's (which stays the cell's: run.json records the override)
    bf16: str | None = None

    @property
    def bf16_setting(self) -> str:
        return self.bf16 or self.config["bf16"]


def cell_job(study: Study, cell: Cell, dataset: Path, run: Path, bf16: str | None = None) -> Job:
    """The job of one cell: its resolved config, its dataset and run directory."""
    cfg = cell_config(study, cell)
    return Job(
        cell=cell.name,
        env=cell.env,
        run=str(run),
        dataset=str(dataset),
        config=cfg.to_dict(),
        targets=study.targets,
        episodes=study.episodes,
        max_steps=study.max_steps,
        threads=study.threads_per_cell,
        bf16=bf16,
    )


def _train_s(run: Path) -> float:
    """Training seconds of a run over all its sessions (not this session's wall time, which
    is near 0 for a run trained before and short for one resumed near its end)."""
    from dtbench.train.rundir import read_metrics, training_seconds

    return round(training_seconds(read_metrics(run)), 1)


def finished_cell(job: Job) -> dict[str, Any] | None:
    """The cell's "done" state when its run is trained (with the cell's config) and swept;
    None when there is work left. Cheap: reads run.json only. The weights are not needed:
    a cell's result is its sweeps, and a published study directory (docs/results) keeps
    run.json, metrics.csv and the sweeps, not the weights, checkpoints or datasets."""
    run = Path(job.run)
    if not all((run / d / "sweep.json").is_file() for d, _ in sweeps_of(job)):
        return None
    if not _trained(job):
        return None
    done = {"status": "done", "resumed": "nothing to do", "train_s": _train_s(run)}
    try:  # the sweeps' own wall times: a study stopped before it recorded them still shows them
        walls = [
            float(json.loads((run / d / "sweep.json").read_text())["protocol"]["wall_s"])
            for d, _ in sweeps_of(job)
        ]
        done["sweep_s"] = round(sum(walls), 1)
    except (ValueError, KeyError, TypeError):
        pass
    return done


def _trained(job: Job) -> bool:
    """Whether the cell's run.json records a finished run with the cell's config."""
    from dtbench.train.config import TrainConfig
    from dtbench.train.rundir import read_run

    try:
        meta = read_run(Path(job.run))
    except UserError:
        return False
    return meta.get("status") == "finished" and (
        TrainConfig.from_dict(meta["config"]) == TrainConfig.from_dict(job.config)
    )


def needs_dataset(job: Job) -> bool:
    """Whether the cell still trains: False when its run finished with the cell's config and
    kept its weights (at most a sweep is missing, and a sweep reads no dataset)."""
    from dtbench.train.rundir import WEIGHTS

    return not ((Path(job.run) / WEIGHTS).is_file() and _trained(job))


def sweeps_of(job: Job) -> list[tuple[str, int | None]]:
    """(directory, kept step) of every sweep a cell makes: its final weights, and each step
    its config keeps (keep_checkpoints: budget curves)."""
    keep = job.config.get("keep_checkpoints") or ()
    return [("sweep", None)] + [(f"sweep-step{n}", int(n)) for n in keep]


class OutOfTime(Exception):
    """A cell's training stopped at a checkpoint: at its pace it would end past its time."""

    def __init__(self, step: int, per_step: float) -> None:
        super().__init__(f"stopped at step {step} by the time limit ({per_step:.2f} s/step)")
        self.step = step


def stop_when_late(tr, job: Job, clock=time.time) -> Callable[[int], None]:
    """An on_step for `Trainer.train` under a time limit (`job.deadline`). Right after each
    checkpoint (the trainer saves it before it calls on_step) it projects the end of training
    from this session's seconds per step so far, and adds the cell's sweeps: the done cells'
    median sweep seconds (`job.sweep_s`) times this session's pace against their training
    seconds per step (`job.step_s`; sweeps ran 1.6-4.4x slower on a machine that trained
    2.3-2.7x slower). When that end falls past the limit it raises OutOfTime: a cell that
    started by the done cells' estimate but trains slower today (another kind of machine, a
    busy day) stops where it can resume instead of running past the limit and losing what it
    trained. By default it stops at once, freeing its worker for a cell that fits; with
    `job.fill` (checkpoints outlive the run) it trains on while its next checkpoint, short
    of its last step, still falls within the limit, so that a cell longer than any one
    session's time still advances from run to run."""
    t0, s0, steps, every = clock(), tr.step, tr.cfg.steps, tr.cfg.checkpoint_every

    def on_step(step: int) -> None:
        if step % every or step >= steps:
            return
        now = clock()
        per_step = (now - t0) / max(step - s0, 1)
        pace = per_step / job.step_s if job.step_s else 1.0
        if now + per_step * (steps - step) + job.sweep_s * pace <= job.deadline:
            return  # it finishes, sweeps included
        if job.fill and step + every < steps and now + per_step * every <= job.deadline:
            return  # its next checkpoint is within the limit: train on to it
        raise OutOfTime(step, per_step)

    return on_step


def run_cell(job: Job) -> dict[str, Any]:
    """Train (or resume) and sweep one cell. Never raises: failures come back as data; a
    cell stopped by its job's time limit comes back pending, resumable from its checkpoint."""
    import torch

    from dtbench.evaluate.sweep import run_sweep
    from dtbench.evaluate.sweepdir import write_sweep
    from dtbench.train.config import TrainConfig
    from dtbench.train.rundir import CHECKPOINT, WEIGHTS, read_run
    from dtbench.train.trainer import resume_run, start_run

    t0 = time.perf_counter()
    run = Path(job.run)
    try:
        torch.set_num_threads(job.threads)
        cfg = TrainConfig.from_dict(job.config)
        done = finished_cell(job)
        if done is not None:
            return {**done, "wall_s": time.perf_counter() - t0}
        tr, how = None, None
        if (run / "run.json").is_file():
            meta = read_run(run)
            if TrainConfig.from_dict(meta["config"]) != cfg:
                raise UserError(f"{run} holds a run with another config than the study's cell")
            finished = meta.get("status") == "finished"
            if finished and (run / WEIGHTS).is_file():
                how = "trained before"  # only a sweep is missing
            elif not finished and (run / CHECKPOINT).is_file():
                opened = resume_run(run, Path(job.dataset), bf16=job.bf16)
                tr = opened[0] if opened else None
                how = f"resumed at step {tr.step}" if tr else "trained before"
        if how is None:  # nothing to continue from: no run yet, a run killed before its first
            # checkpoint, or a fresh clone of a published study (no weights, no checkpoint)
            if run.exists():
                shutil.rmtree(run)
            tr, _ = start_run(Path(job.dataset), cfg, run, bf16=job.bf16)
            how = "trained from scratch"
        if tr is not None:
            late = None if job.deadline is None else stop_when_late(tr, job)
            tr.finish(tr.train(on_step=late))
        t1 = time.perf_counter()
        for folder, step in sweeps_of(job):
            if tr is None and (run / folder / "sweep.json").is_file():
                continue  # trained before and swept before
            s = run_sweep(  # at the precision the cell trains in (a study keeps one)
                run,
                job.targets,
                job.episodes,
                bf16=job.bf16_setting,
                max_steps=job.max_steps,
                step=step,
            )
            write_sweep(s, run / folder, force=True)
        t2 = time.perf_counter()
        return {
            "status": "done",
            "resumed": how,
            "wall_s": t2 - t0,
            "train_s": _train_s(run),
            "sweep_s": round(t2 - t1, 1),
        }
    except OutOfTime as e:
        wall = time.perf_counter() - t0
        return {"status": "pending", "stopped_at": e.step, "resumed": str(e), "wall_s": wall}
    except UserError as e:
        return {"status": "failed", "error": str(e), "wall_s": time.perf_counter() - t0}
    except Exception as e:  # a bug in a cell must not stop the other cells
        tb = traceback.format_exception_only(type(e), e)[-1].strip()
        return {"status": "failed", "error": tb, "wall_s": time.perf_counter() - t0}
