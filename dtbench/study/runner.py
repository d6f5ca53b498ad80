"""Run a study: build its datasets, train and sweep every cell, write the report.

    OUT/study.toml        the study file as run
    OUT/datasets/ENV-LEVEL.hdf5
    OUT/runs/CELL/        each cell's run directory, with its sweep in CELL/sweep/
    OUT/study.json        each cell's state (done / failed with its error), updated live
    OUT/report/           the report of the whole study

Restarting a study skips finished cells, resumes interrupted training from its checkpoint
(exactly, so the results equal an uninterrupted study's) and redoes missing sweeps.
cells.py runs one cell, executors.py runs many, state.py keeps study.json and the lock.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from dtbench.behavior.kernels import KERNEL_FREE, blas_core, runnable
from dtbench.errors import UserError
from dtbench.provenance import utc_now
from dtbench.study.cells import Job, cell_job, finished_cell, needs_dataset
from dtbench.study.consistency import (
    check_precision,
    data_error,
    data_refusal,
    machine_kind,
    mode_here,
    precision_refusals,
    trained_on,
)
from dtbench.study.executors import local_executor, ray_executor
from dtbench.study.spec import Cell, Study, name_parts
from dtbench.study.state import (
    StateFile,
    cell_estimates,
    env_kind_paces,
    lock_study,
    step_estimate,
    sweep_estimate,
    todays_pace,
    trained_steps,
)


def dataset_path(out: Path, key: str) -> Path:
    return out / "datasets" / f"{key}.hdf5"


def prepare_datasets(
    study: Study,
    out: Path,
    progress=None,
    needed: set[str] | None = None,
    state=None,
    refusal: Callable[[str, Path], object] | None = None,
    refused: Callable[[str, object, list[str]], None] | None = None,
    note: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Collect each (env, level) dataset once; reuse a valid file made with the same seed
    and size. `needed` limits it to those datasets (ENV-LEVEL: the ones a cell still has to
    train on); `state` records each accepted collection's wall time and BLAS kernels.

    `refusal(key, path)` sees each dataset as soon as it is ready: None accepts it, anything
    else is why it is not the data the study's cells trained on. A refused one is collected
    again on each other set of BLAS kernels this processor runs (dtbench.behavior.kernels:
    the data follow from the kernels, not from the machine), the kernels that made the
    env's or the dataset's accepted data first, and the first accepted is kept; if none is,
    `refused(key, why, kernels tried)` is told (it raises, so that data another kind of
    machine made stop the study after one dataset, or returns to go on without it)."""
    from dtbench.data.format import load

    here = blas_core()
    paths, mediums, pinned = {}, {}, {}
    # medium before medium-expert, whose first half a fresh medium dataset already holds
    order = sorted(study.datasets, key=lambda d: d[1] == "medium-expert")
    for env_name, level in order:
        key = f"{env_name}-{level}"
        if needed is not None and key not in needed:
            continue
        path = dataset_path(out, key)
        if path.exists():
            try:
                t = load(path)
                same = (
                    t.attrs.get("seed") == study.data_seed
                    and (study.transitions is None or t.num_transitions == study.transitions)
                    and (level == "random" or t.attrs.get("policy_set", "v1") == study.policies)
                )
            except UserError:
                same = False
            if not same:
                path.unlink()
        # the kernels that made this dataset's or this env's accepted data before, first
        known = (state.datasets.get(key, {}).get("blas_core") if state else None) or pinned.get(
            env_name
        )
        cores = sorted(runnable(), key=lambda c: c != known)
        record = None
        if not path.exists():
            first = known if known in cores and known != here else None
            got = first and _collect(study, env_name, level, path, mediums, first, progress, note)
            t, record = got or _collect(study, env_name, level, path, mediums, None, progress)
        why = None if refusal is None else refusal(key, path)
        free = level in KERNEL_FREE  # data no BLAS made: none to try
        tried = [] if free else [t.attrs.get("blas_core") or "unknown"]
        for core in [c for c in cores if c not in tried] if why is not None and not free else []:
            got = _collect(study, env_name, level, path, mediums, core, progress, note)
            if got is None:  # OpenBLAS did not take the pin: the file is the last try's
                continue
            t, record = got
            tried.append(core)
            why = refusal(key, path)
            if why is None:
                break
        if why is not None:
            refused(key, why, tried)
            continue
        if t.attrs.get("blas_core") not in (None, here):
            pinned[env_name] = t.attrs["blas_core"]
        if level == "medium":
            mediums[env_name] = path
        paths[key] = path
        if record is not None and state is not None:
            state.dataset(key, machine_kind(), **record)
    return paths


def _collect(study, env_name, level, path, mediums, core, progress, note=None):
    """Collect one dataset into `path`, in this process (`core` None) or on OpenBLAS's
    `core` kernels in a fresh one; (the dataset, its study.json record), or None where the
    fresh process failed (told to `note`; `path` is left as it was)."""
    from dtbench.behavior.kernels import collect_with
    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import load, save
    from dtbench.envs import get_env

    t0 = time.perf_counter()
    if core is None:
        medium = load(mediums[env_name]) if env_name in mediums else None
        t = build_dataset(
            get_env(env_name),
            level,
            study.transitions,
            seed=study.data_seed,
            progress=progress,
            policy_set=study.policies,
            medium=medium,
        )
        save(t, path)
    else:
        if note is not None:
            note(f"collecting {env_name}-{level} on OpenBLAS's {core} kernels")
        try:
            collect_with(
                core, path, env_name, level, study.transitions, study.data_seed,
                study.policies, medium=mediums.get(env_name),
            )  # fmt: skip
        except RuntimeError as e:
            if note is not None:
                note(str(e))
            return None
        t = load(path)
    record = dict(
        transitions=t.num_transitions,
        collect_s=round(time.perf_counter() - t0, 1),
        collected_at=utc_now(),
        **({"blas_core": t.attrs["blas_core"]} if t.attrs.get("blas_core") else {}),
    )
    return t, record


def select_cells(
    study: Study, envs: list[str] | None, datasets: list[str] | None = None
) -> list[Cell]:
    """The cells to run now, seed-major: every configuration's first seed before any second
    one, so that a study stopped part-way has the whole grid at fewer seeds. `envs` limits
    the run to those envs, `datasets` (ENV-LEVEL) to those datasets, both when both are given
    (the others stay pending in study.json): a level whose data are the same on every
    machine (medium-replay, cut from a shipped buffer) can then go on where the env's other
    levels would be refused (dtbench.study.consistency)."""
    from dtbench.envs import get_env

    chosen = study.cells
    if datasets:
        keys = list(dict.fromkeys(c.dataset for c in study.cells))
        missing = sorted(set(datasets) - set(keys))
        if missing:
            raise UserError(
                f"--dataset {', '.join(missing)}: not in study {study.name} "
                f"(its datasets: {', '.join(keys)})"
            )
        chosen = [c for c in chosen if c.dataset in datasets]
    if envs:
        names = {get_env(e).name for e in envs}
        missing = names - {c.env for c in study.cells}
        if missing:
            raise UserError(
                f"--env {', '.join(sorted(missing))}: not in study {study.name} "
                f"(its envs: {', '.join(dict.fromkeys(c.env for c in study.cells))})"
            )
        chosen = [c for c in chosen if c.env in names]
    if not chosen:
        raise UserError("no cell of the study is of both --env and --dataset")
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
    deadline: float | None = None,
    report: bool = False,
    datasets: list[str] | None = None,
    bf16: str | None = None,
    fill: bool = False,
    skip_refused: bool = False,
    note: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """The study's cells (those of `envs` and `datasets` only, when given: `select_cells`);
    returns every cell's state.
    With `deadline` (a time.time()), no cell starts that would not finish by then, going by
    `time_limit_fits`, and a started cell whose training turns out too slow to end by then
    (less its sweeps' expected seconds) stops at a checkpoint (`cells.stop_when_late`);
    both stay pending (local executor only). With `fill` too, a cell that cannot finish
    trains on to its last checkpoint before the deadline, and a worker that no cell fits
    takes one that reaches a checkpoint in time (`time_limit_advances`). `bf16` (on, off)
    trains and sweeps this session's cells at that setting in place of their config's auto,
    which stays theirs: an env made in bf16 goes on where auto means fp32 (a CPU without
    bf16 hardware, on emulated bf16 matmuls: dtbench.device.bf16_kernels), still one
    precision per env. With `report`, the study's report is written to out/report at the
    end, still under the lock, so that no other study process writes cells while the report
    reads them. With `skip_refused`, an env whose cells this machine would train in another
    precision, and a dataset whose collections here are not its cells' on any BLAS kernels
    this processor runs (`prepare_datasets`; or were refused before on this kind of machine:
    study.json's "refused_on"), are skipped, each told to `note`,
    and the rest run; without it the first such stops the study (`check_precision`,
    `data_error`)."""
    out = Path(out)
    chosen = select_cells(study, envs, datasets)
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if bf16 is not None and bf16 not in ("on", "off"):
        raise UserError(f"--bf16 must be on or off, got {bf16!r}")
    if deadline is not None and executor != "local":
        raise UserError("--time-limit works with the local executor only")
    if fill and deadline is None:
        raise UserError("--fill goes with --time-limit (it fills the time limit)")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    lock = lock_study(out)  # another study on this directory is refused
    try:
        cells = _run_locked(
            study, out, chosen, executor, address, live, workers, deadline, bf16, fill,
            skip_refused, note,
        )  # fmt: skip
        if report:
            write_study_report(study, out)
        return cells
    finally:
        lock.close()


def _run_locked(
    study, out, chosen, executor, address, live, workers, deadline=None, bf16=None, fill=False,
    skip_refused=False, note=None,
) -> dict[str, dict]:  # fmt: skip
    if Path(study.source).resolve() != (out / "study.toml").resolve():
        shutil.copyfile(study.source, out / "study.toml")
    state = StateFile(out, study, now={c.name for c in chosen})

    def on_event(name: str, info: dict) -> None:
        state.update(name, **info)
        if live is not None:
            live(state.cells)

    jobs = []
    for c in chosen:
        try:
            run = out / "runs" / c.name
            jobs.append(cell_job(study, c, dataset_path(out, c.dataset), run, bf16))
        except UserError as e:  # a cell whose config is invalid fails alone
            on_event(c.name, {"status": "failed", "error": str(e)})
    if live is not None:
        live(state.cells)  # the state the study starts from
    cells, jobs = jobs, order_jobs(jobs, state.found_done)
    if live is not None:
        live(state.cells)  # the cells found done, at once
    jobs = _admitted(study, out, state, cells, jobs, skip_refused, note or (lambda m: None))
    if deadline is not None:  # a cell that turns out too slow stops at a checkpoint
        jobs = [
            replace(
                j,
                deadline=deadline,
                sweep_s=sweep_estimate(state.cells, j.cell),
                step_s=step_estimate(state.cells, j.cell, j.config["steps"]),
                fill=fill,
            )
            for j in jobs
        ]
    if executor == "local":
        fits = None if deadline is None else time_limit_fits(out, state, deadline)
        advances = time_limit_advances(out, state, deadline) if fill else None
        if advances is not None:
            fits = begun_first(fits, advances)
        local_executor(jobs, study.threads_per_cell, on_event, workers, fits, advances)
    elif executor == "ray":
        ray_executor(jobs, study.threads_per_cell, on_event, address)
    else:
        raise UserError(f"unknown executor '{executor}': local or ray")
    return state.cells


def _admitted(study, out, state, cells, jobs, skip, note) -> list[Job]:
    """Check precision (before any collection) and then each dataset as it is collected:
    without `skip` the first refusal stops the study; with it the refused env's or dataset's
    jobs are dropped (a job left only a sweep needs no dataset), told to `note` and marked
    in study.json ("skipped", until the next run) to stay pending. A refused
    collection is recorded in study.json under its kind of machine, so that a later run of
    that kind skips it without collecting it again."""
    refused = precision_refusals(cells, jobs)
    if refused and not skip:
        check_precision(cells, jobs)
    for env, why in refused.items():
        note(f"skipped {env}: {why}")
    for j in jobs:
        if j.env in refused:
            state.update(j.cell, skipped=f"{j.env}: another precision here")
    jobs = [j for j in jobs if j.env not in refused]
    # only the datasets that cells still train on: a finished study, a published one
    # (results without datasets), or one that lacks only sweeps collects nothing
    needed = {Path(j.dataset).stem for j in jobs if needs_dataset(j)}
    kind, skipped = machine_kind(), set()
    free = {f"{e}-{lv}" for e, lv in study.datasets if lv in KERNEL_FREE}
    for key in sorted(needed) if skip else []:
        # refused on every set of kernels it depends on that this machine runs
        before = state.datasets.get(key, {}).get("refused_on", {}).get(kind)
        tried = set(before.get("kernels", [])) if isinstance(before, dict) else None
        if tried is not None and (key in free or set(runnable()) <= tried):
            why = f"refused before ({before['fingerprint'][:20]}…, not its cells' data)"
            note(f"skipped {key}: its collection on this kind of machine ({kind}) was {why}")
            skipped.add(key)
    for key in sorted(needed - skipped - free):  # kernels this processor cannot run
        made = state.datasets.get(key, {}).get("blas_core")
        if made and made not in runnable() and made != blas_core() and trained_on(cells, key):
            why = (
                f"{key}: its cells' data were collected on OpenBLAS's {made} kernels, which "
                f"this processor does not run ({blas_core()} here)"
            )
            if not skip:
                raise data_error(why)
            note(f"skipped {key}: {why}")
            skipped.add(key)

    def refused(key: str, why: tuple[str, str], tried: list[str]) -> None:
        state.refused(key, kind, why[1], tried)
        told = why[0] + (f" (collected on OpenBLAS's {', '.join(tried)} kernels)" if tried else "")
        if not skip:
            raise data_error(told)
        note(f"skipped {key}: {told}")
        skipped.add(key)

    prepare_datasets(
        study, out, needed=needed - skipped, state=state,
        refusal=lambda key, path: data_refusal(cells, key, path), refused=refused, note=note,
    )  # fmt: skip
    kept = []
    for j in jobs:
        if needs_dataset(j) and Path(j.dataset).stem in skipped:
            state.update(j.cell, skipped=f"{Path(j.dataset).stem}: other data here")
        else:
            kept.append(j)
    return kept


def time_limit_fits(
    out: Path, state: StateFile, deadline: float, clock=time.time, kind: str | None = None
):
    """fits(job): whether the job's cell, started now, is expected to finish by `deadline`.
    Its expected seconds are `cell_estimates`' (the done cells of its configuration, less
    what a started cell has trained), read afresh at each start so that every cell that
    finishes counts; a cell with no done cell of its configuration counts as the longest
    expected cell, and when no cell has one, cells start (their cost cannot be known). The
    seconds are scaled by `todays_pace`: the cells running now, against their done twins;
    until one has trained long enough, this `kind` of machine's pace in its done cells
    in the job's mode (`kind_paces`; default: this machine's)."""
    prior = _kind_prior(out, state, kind)

    def fits(job: Job) -> bool:
        s = _expected_s(cell_estimates(out, state.cells), job.cell)
        if s is None:
            return True
        return clock() + s * todays_pace(out, state.cells, default=prior(job)) <= deadline

    return fits


def time_limit_advances(
    out: Path, state: StateFile, deadline: float, clock=time.time, kind: str | None = None
):
    """advances(job): whether the job's cell, started now, is expected to reach its next
    checkpoint by `deadline` (`--fill`: a begun cell, first, and a worker that no cell fits;
    it trains to its last checkpoint before the limit and resumes on a later run; see
    `begun_first`). Its seconds per step are its
    `cell_estimates` seconds over its steps still to train (sweeps included: an over- rather
    than an underestimate), at `todays_pace` (or `kind_paces`, as in `time_limit_fits`); a
    cell with none goes by the longest expected."""
    prior = _kind_prior(out, state, kind)

    def advances(job: Job) -> bool:
        trained = trained_steps(out, state.cells)
        s = _expected_s(cell_estimates(out, state.cells, trained), job.cell)
        if s is None:
            return True
        steps, every = job.config["steps"], job.config["checkpoint_every"]
        done = min(trained.get(job.cell, 0), steps - 1)
        to_next = min(every - done % every, steps - done)
        per_step = s / (steps - done)
        pace = todays_pace(out, state.cells, default=prior(job))
        return clock() + per_step * to_next * pace <= deadline

    return advances


def _kind_prior(out: Path, state: StateFile, kind: str | None) -> Callable[[Job], float]:
    """prior(job): this kind of machine's (or `kind`'s) pace in the job's mode here over its
    env's done cells, else every env's (`env_kind_paces`), read once per env and run (its own
    done cells barely move it); 1 for a mode it has none of."""
    kind = kind or machine_kind()
    by_env: dict[str, dict[str, float]] = {}

    def prior(job: Job) -> float:
        env = name_parts(job.cell)[0]
        if env not in by_env:
            by_env[env] = env_kind_paces(out, state.cells, kind, env)
        return by_env[env].get(mode_here(job), 1.0) if by_env[env] else 1.0

    return prior


def begun_first(fits: Callable[[Job], bool], advances: Callable[[Job], bool]):
    """With `--fill`, what may start as a cell that fits: a cell begun before (its run folder
    holds a run.json; `order_jobs` puts these first) that gets to a checkpoint in time, or
    any cell that finishes in time. Work begun is finished before new work starts, so that
    a cell longer than any session goes on in every session, not only at their ends."""
    return lambda job: ((Path(job.run) / "run.json").is_file() and advances(job)) or fits(job)


def _expected_s(each: dict[str, float | None], name: str) -> float | None:
    """A cell's expected seconds for a time limit: its `cell_estimates` seconds; with no done
    cell of its configuration, the longest expected cell's; None when no cell has one (its
    cost cannot be known, so it starts)."""
    s = each.get(name)
    if s is None:
        s = max((v for v in each.values() if v is not None), default=None)
    return s


def order_jobs(jobs: list[Job], on_event: Callable) -> list[Job]:
    """The jobs left to run. Cells already trained and swept are recorded done here, not
    queued behind hours of other cells; cells a stopped study had begun (their run folder
    holds a run.json: training to resume or a sweep to redo) go first, so that work begun is
    finished before new work starts. Otherwise the seed-major order of `select_cells` stands."""
    todo = []
    for job in jobs:
        done = finished_cell(job)
        if done is not None:
            on_event(job.cell, done)
        else:
            todo.append(job)
    return sorted(todo, key=lambda j: not (Path(j.run) / "run.json").is_file())  # stable


def write_study_report(study: Study, out: Path) -> Path | None:
    from dtbench.report import build, write_report

    try:
        r = build([out / "runs"], n_boot=study.bootstrap)
    except UserError:
        return None  # no cell finished: nothing to report
    return write_report(r, out / "report", force=True)
