"""Where a study's cells run: worker processes on this machine, or a Ray cluster."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable
from typing import Any

from dtbench.errors import UserError
from dtbench.study import cells
from dtbench.study.cells import Job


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
    jobs: list[Job],
    threads: int,
    on_event: Callable,
    workers: int | None = None,
    fits: Callable[[Job], bool] | None = None,
    advances: Callable[[Job], bool] | None = None,
) -> list[Job]:
    """Cells in parallel processes: `workers` at once, by default as many as the cores
    allow at `threads` each. With `fits`, a cell starts only when fits(job) says it still
    can (a time limit): a worker that frees takes the first cell in order that fits, and the
    cells none of which fits any more are not started. With `advances` too, a worker that no
    cell fits takes the first cell in order that advances(job) (it gets to a checkpoint in
    the time left; `--fill`). Returns the cells not started (the study's pending)."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool
    from multiprocessing import get_context

    if not jobs:
        return []
    if workers is None:
        workers = (os.cpu_count() or 1) // threads
    workers = max(1, min(len(jobs), workers))
    todo = list(jobs)

    def next_job() -> Job | None:
        if fits is None:
            return todo.pop(0) if todo else None
        for ok in (fits, advances):  # a cell that finishes in time first
            for i, job in enumerate(todo):
                if ok is not None and ok(job):
                    return todo.pop(i)
        return None

    def held() -> list[Job]:
        for job in todo:
            on_event(job.cell, {"status": "pending"})
        return todo

    if workers == 1:
        while (job := next_job()) is not None:
            on_event(job.cell, {"status": "running"})
            on_event(job.cell, cells.run_cell(job))
        return held()
    ctx = get_context("spawn")
    started = ctx.Queue()  # workers put their pid when they start, a cell's name when they begin it
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(), started)
    )
    pids: set[int] = set()
    futures: dict = {}
    pending: set = set()

    def submit() -> None:  # fill the free workers
        while len(pending) < workers and (job := next_job()) is not None:
            try:
                f = pool.submit(_announced, cells.run_cell, job)
            except BrokenProcessPool:  # a worker died: no cell can start in this pool
                for j in [job, *todo]:
                    on_event(j.cell, _DIED)
                todo.clear()
                return
            futures[f] = job.cell
            pending.add(f)

    try:
        for job in jobs:
            on_event(job.cell, {"status": "queued"})
        submit()
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            _drain(started, futures, on_event, pids)
            for f in finished:
                try:
                    result = f.result()
                except BrokenProcessPool:  # a worker died (killed, out of memory): pool gone
                    result = _DIED
                on_event(futures[f], result)
            if finished:
                submit()
    except BaseException:
        # SIGTERM (SystemExit) or Ctrl-C: stop now. Leaving the pool's `with` would wait for
        # the running cells to finish, and run every queued one, before the study exits.
        # The workers die like a killed study's: their cells resume from the last checkpoint.
        _drain(started, futures, lambda *a: None, pids)
        for pid in pids:  # every worker told us its pid when it started
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    started.close()
    return held()


_DIED = {
    "status": "failed",
    "error": "its worker process died before the cell finished; run the study again to retry it",
}
_STARTED = None  # in a worker: the queue that tells the study process a cell has begun


def _init_worker(parent: int, started) -> None:
    global _STARTED
    _STARTED = started
    started.put(os.getpid())
    _exit_with_parent(parent)


def _announced(fn: Callable, job: Job) -> dict[str, Any]:
    """Runs in a worker: say the cell has begun, then run it (`fn` is run_cell, passed in
    so that tests can replace it)."""
    if _STARTED is not None:
        _STARTED.put(job.cell)
    return fn(job)


def _drain(started, futures: dict, on_event: Callable, pids: set[int]) -> None:
    """Mark running the cells workers have begun (and not yet finished) since the last look,
    and note the pids of workers that have started."""
    import queue

    running = {name for f, name in futures.items() if not f.done()}
    while True:
        try:
            msg = started.get_nowait()
        except queue.Empty:
            return
        if isinstance(msg, int):
            pids.add(msg)
        elif msg in running:
            on_event(msg, {"status": "running"})


def ray_executor(
    jobs: list[Job], threads: int, on_event: Callable, address: str | None = None
) -> None:
    """Cells as Ray tasks, each asking for `threads` CPUs. The study directory must be
    visible to the workers (one machine, or a shared filesystem)."""
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray needs Ray: pip install 'dtbench[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            # a Ray started here runs its workers at niceness 15 unless told otherwise: the
            # cells are the study's work, not a background chore, and at 15 they yield to
            # any other load (beside 2 busy cores a smoke cell took 80 s against 5 s)
            os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(
            address=address, include_dashboard=False, log_to_driver=False, configure_logging=False
        )
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(cells.run_cell)
        refs = {task.remote(job): job.cell for job in jobs}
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
