"""A study directory's state: study.json, the lock that keeps a second study out, status."""

from __future__ import annotations

import os
import statistics
from pathlib import Path
from typing import Any

from dtbench.errors import UserError
from dtbench.fsutil import read_json, write_json
from dtbench.provenance import utc_now
from dtbench.study.spec import Study, name_parts

STATE = "study.json"
STALE = ("running", "queued")  # what a study process's cells are while it lives


class StateFile:
    """study.json. The cells to run now start as pending; the others keep their state, but
    running or queued ones, which a dead study left (this process holds the directory's
    lock, so no other runs): they are pending. A cell to run now that an earlier run
    recorded done and that is found done again keeps that record (`found_done`): how it was
    made and when are the study's history, not this run's."""

    def __init__(self, out: Path, study: Study, now: set[str] | None = None) -> None:
        self.path = out / STATE
        doc = read_json(self.path) if self.path.exists() else {}
        old = doc.get("cells", {})
        self.datasets: dict[str, dict] = doc.get("datasets", {})
        self.cells: dict[str, dict] = {}
        self._done_before = {k: dict(v) for k, v in old.items() if v.get("status") == "done"}
        for c in study.cells:
            # a cell an earlier run's time limit stopped ("stopped_at") is pending like any:
            # its pace was that run's, not this one's (`todays_pace`); one an earlier run
            # skipped ("skipped": --skip-refused) is for this run to check again
            before = {
                k: v for k, v in old.get(c.name, {}).items() if k not in ("stopped_at", "skipped")
            }
            if now is None or c.name in now or before.get("status") in STALE:
                before = {k: v for k, v in before.items() if k != "status"}
            self.cells[c.name] = {"status": "pending", **before}
        self.study = study
        self.write()

    def update(self, name: str, **kw) -> None:
        self.cells[name].update(kw, updated_at=utc_now())
        self.write()

    def found_done(self, name: str, info: dict) -> None:
        """A cell whose run is found trained and swept: done, with the record of the run that
        made it where study.json has one, else `info` ("nothing to do": made elsewhere)."""
        if name in self._done_before:
            self.cells[name] = dict(self._done_before[name])
            self.write()
        else:
            self.update(name, **info)

    def dataset(self, key: str, kind: str | None = None, **kw) -> None:
        """The collection the study's cells train on, made on `kind` of machine: its
        refusals on other kinds are kept, one on `kind` (on other kernels) is dropped."""
        refused = dict(self.datasets.get(key, {}).get("refused_on", {}))
        refused.pop(kind, None)
        self.datasets[key] = {**kw, **({"refused_on": refused} if refused else {})}
        self.write()

    def refused(self, key: str, kind: str, fingerprint: str, kernels: list[str]) -> None:
        """Collections of `key` on `kind` of machine, on each of `kernels` (OpenBLAS's), that
        are not the cells' data; `fingerprint`: the last one's."""
        entry = {"fingerprint": fingerprint, "kernels": kernels}
        self.datasets.setdefault(key, {}).setdefault("refused_on", {})[kind] = entry
        self.write()

    def write(self) -> None:
        write_json(
            self.path,
            {
                "name": self.study.name,
                "source": self.study.source,
                "datasets": self.datasets,
                "cells": self.cells,
            },
        )


LOCK = ".study.lock"


def lock_study(out: Path):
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
    process runs there now (without one, a dead run's running or queued cells show as pending:
    they resume when it is started again)."""
    path = out / STATE
    if not path.is_file():
        raise UserError(f"no study in {out} (it has no {STATE})")
    doc = read_json(path)
    cells = doc.get("cells", {})
    holder = lock_holder(out)
    if holder is None:  # no study process: what a dead one left running waits to resume
        for c in cells.values():
            if c.get("status") in STALE:
                c["status"] = "pending"
    trained = trained_steps(out, cells)
    for name, step in trained.items():  # a cell the pool is on shows as queued: say how far
        cells[name]["resumed"] = f"trained to step {step}"
    counts: dict[str, int] = {}
    for c in cells.values():
        counts[c.get("status", "pending")] = counts.get(c.get("status", "pending"), 0) + 1
    done = [c for c in cells.values() if c.get("status") == "done"]
    left = _time_left(out, cells, trained)
    from dtbench.study.consistency import machine_kind, made_on

    kind = machine_kind()

    return {
        "name": doc.get("name"),
        "running": holder,
        "counts": counts,
        "cells": cells,
        "datasets": doc.get("datasets", {}),
        "train_s": sum(c.get("train_s", 0.0) for c in done),
        "sweep_s": sum(c.get("sweep_s", 0.0) for c in done),
        "left_s": sum(e["s"] for e in left.values()),
        "left_unknown": sum(e["unknown"] for e in left.values()),
        "left_by_env": left,
        "made_on": made_on(out, cells),
        "kind": kind,
        "left_here": _left_here(out, cells, left, kind),
    }


def _left_here(out: Path, cells: dict[str, dict], left: dict[str, dict], kind: str):
    """The time left at `kind` of machine's pace: {mode: (seconds, pace)}, each env's share
    scaled by `env_kind_paces`; {} where this kind made no done cell beside a twin."""
    by_env = {env: env_kind_paces(out, cells, kind, env) for env in left}
    total = sum(e["s"] for e in left.values())
    here = {}
    for mode, pace in kind_paces(out, cells, kind).items():
        s = sum(e["s"] * by_env[env][mode] for env, e in left.items())
        here[mode] = (s, s / total if total else pace)
    return here


def env_kind_paces(out: Path, cells: dict[str, dict], kind: str, env: str) -> dict[str, float]:
    """`kind_paces` over `env`'s done cells (an env's twins were made on its own kinds:
    halfcheetah's family 26 EPYC cells ran ×0.68 their twins', ×0.84 pooled with hopper's),
    mode by mode over every env's where this kind made none of `env`'s."""
    mine = {n: c for n, c in cells.items() if name_parts(n)[0] == env}
    return {**kind_paces(out, cells, kind), **kind_paces(out, mine, kind)}


def trained_steps(out: Path, cells: dict[str, dict]) -> dict[str, int]:
    """The step each unfinished cell's run has reached (the last row of its metrics.csv),
    for the cells whose run has begun and holds what it goes on from (a checkpoint, or the
    final weights of a run that only lacks a sweep). A run without either, as a fresh clone
    or a lost machine leaves it, trains again from step 0: it is not counted."""
    from dtbench.train.rundir import CHECKPOINT, WEIGHTS

    trained: dict[str, int] = {}
    for name, c in cells.items():
        run = out / "runs" / name
        metrics = run / "metrics.csv"
        if c.get("status") == "done" or not metrics.is_file():
            continue
        if (run / CHECKPOINT).is_file() or (run / WEIGHTS).is_file():
            lines = metrics.read_text().strip().splitlines()
            if len(lines) > 1 and lines[-1].split(",")[0].isdigit():
                trained[name] = int(lines[-1].split(",")[0])
    return trained


def cell_estimates(
    out: Path, cells: dict[str, dict], trained: dict[str, int] | None = None
) -> dict[str, float | None]:
    """Each unfinished cell's expected seconds: the median training + sweep seconds of the
    done cells of its configuration (the cell name less dataset and seed) in its env where
    it has some (episode lengths, and the kind of machine an env is made on, differ between
    envs); else the median of its configuration's done cells in the other envs, times how
    much slower its env ran the configurations done in both (`_env_ratio`); less the part of
    a started cell's training already done (`trained`, as `trained_steps` gives it); None
    for a cell with no done cell of its configuration to go by."""
    trained = trained_steps(out, cells) if trained is None else trained
    cost: dict[tuple[str, str], list[float]] = {}  # (env, config) -> each done cell's seconds
    for name, c in cells.items():
        if c.get("status") == "done" and c.get("train_s"):
            cost.setdefault(name_parts(name), []).append(c["train_s"] + c.get("sweep_s", 0.0))
    ratio: dict[str, float] = {}
    each: dict[str, float | None] = {}
    for name, c in cells.items():
        if c.get("status") == "done":
            continue
        env, config = name_parts(name)
        if (env, config) in cost:
            s = statistics.median(cost[env, config])
        else:
            s = _elsewhere(cost, env, config)
            if s is None:
                each[name] = None
                continue
            if env not in ratio:
                ratio[env] = _env_ratio(cost, env)
            s *= ratio[env]
        if name in trained:  # a started cell: the share of its steps still to train
            try:
                steps = read_json(out / "runs" / name / "run.json")["config"]["steps"]
                s *= 1.0 - min(1.0, trained[name] / steps)
            except (OSError, KeyError, TypeError, ZeroDivisionError, UserError):
                pass
        each[name] = s
    return each


def todays_pace(
    out: Path, cells: dict[str, dict], window: int = 1000, default: float = 1.0
) -> float:
    """How much slower (> 1) or faster (< 1) the cells train now than the done cells they
    are costed by: for each cell running now whose configuration has done cells in its env,
    its training seconds per step over its last `window` steps (the rows of its metrics.csv)
    over those cells' median training seconds per step; the median over such cells. A cell
    this run's time limit stopped (`stopped_at`) counts like a running one: it trained today.
    A cell counts once its rows span half the window; `default` where none does (a run's
    first picks: `kind_paces`). The same machine kind can run a quarter slower on a busy day
    than when its done cells ran, and a time limit that goes by their seconds alone starts
    cells that overrun it."""
    from dtbench.train.rundir import read_metrics

    train: dict[tuple[str, str], list[float]] = {}
    for name, c in cells.items():
        if c.get("status") == "done" and c.get("train_s"):
            train.setdefault(name_parts(name), []).append(c["train_s"])
    paces = []
    for name, c in cells.items():
        today = c.get("status") == "running" or "stopped_at" in c
        if not today or name_parts(name) not in train:
            continue
        run = out / "runs" / name
        try:
            steps = read_json(run / "run.json")["config"]["steps"]
            rows = read_metrics(run)
            last = (rows[-1]["step"], rows[-1]["elapsed_s"])
            first = next((r["step"], r["elapsed_s"]) for r in rows if r["step"] >= last[0] - window)
        except (OSError, KeyError, TypeError, IndexError, UserError):
            continue
        if last[0] - first[0] < window / 2 or last[1] <= first[1] or not steps:
            continue
        now = (last[1] - first[1]) / (last[0] - first[0])
        paces.append(now / (statistics.median(train[name_parts(name)]) / steps))
    return statistics.median(paces) if paces else default


def kind_paces(out: Path, cells: dict[str, dict], kind: str) -> dict[str, float]:
    """How much slower (> 1) or faster (< 1) `kind` of machine (`consistency.cpu_label`)
    trained its done cells in each mode (`consistency.mode_of`: precision, emulated bf16 or
    not) than the same configurations' done cells made otherwise: {mode: the median, over
    the done cells whose run.json names that kind and mode, of each one's training seconds
    over the median of its configuration's other done cells in its env}; a mode without
    such twins is left out (a kind not seen before: {}). It is a run's pace before any of its
    cells has trained long enough for `todays_pace`: the kinds a study meets differ 4× and
    more (AMX Xeon, AVX-512 BF16 EPYCs, bf16 emulated on AVX2), and a run that began at pace
    1 on a slow kind started cells it could not finish."""
    from dtbench.study.consistency import cpu_label, mode_of

    made: dict[tuple[str, str], list[tuple[float, str | None]]] = {}  # -> (s, mode if kind)
    for name, c in cells.items():
        if c.get("status") != "done" or not c.get("train_s"):
            continue
        run = out / "runs" / name
        try:
            meta = read_json(run / "run.json")
            mode = mode_of(run, meta) if cpu_label(meta) == kind else None
        except (OSError, UserError, AttributeError):
            continue
        made.setdefault(name_parts(name), []).append((c["train_s"], mode))
    ratios: dict[str, list[float]] = {}
    for runs in made.values():
        for s, mode in runs:
            other = [t for t, m in runs if m != mode]
            if mode is not None and other:
                ratios.setdefault(mode, []).append(s / statistics.median(other))
    return {mode: statistics.median(r) for mode, r in ratios.items()}


def sweep_estimate(cells: dict[str, dict], name: str) -> float:
    """The median sweep seconds of the done cells of `name`'s configuration in its env (0
    where none is): what a time limit keeps back from a cell's training for its sweeps."""
    xs = _twins(cells, name, "sweep_s")
    return statistics.median(xs) if xs else 0.0


def step_estimate(cells: dict[str, dict], name: str, steps: int) -> float | None:
    """The median training seconds per step of the done cells of `name`'s configuration in
    its env (None where none is), each trained for `steps`: the pace a session's own is
    measured against, to scale its sweeps' expected seconds."""
    xs = _twins(cells, name, "train_s")
    return statistics.median(xs) / steps if xs and steps else None


def _twins(cells: dict[str, dict], name: str, key: str) -> list[float]:
    """`key` of each done cell of `name`'s configuration in its env (the cell name less seed)."""
    return [
        c[key]
        for n, c in cells.items()
        if c.get("status") == "done"
        and c.get(key) is not None
        and name_parts(n) == name_parts(name)
    ]


def _elsewhere(cost: dict, env: str, config: str) -> float | None:
    """The median seconds of the configuration's done cells in the envs other than `env`."""
    xs = [s for (e, c), v in cost.items() if c == config and e != env for s in v]
    return statistics.median(xs) if xs else None


def _env_ratio(cost: dict, env: str) -> float:
    """How much longer `env`'s cells take than the same configurations' cells in the other
    envs: the median, over the configurations done in both, of the ratio of their medians
    (1 where none is): an env made on a slower kind of machine, or with longer episodes,
    costs a configuration it has not yet run as much more as it costs the ones it has."""
    ratios = []
    for e, config in cost:
        other = _elsewhere(cost, env, config) if e == env else None
        if other:
            ratios.append(statistics.median(cost[e, config]) / other)
    return statistics.median(ratios) if ratios else 1.0


def _time_left(out: Path, cells: dict[str, dict], trained: dict[str, int]) -> dict[str, dict]:
    """Per env, its unfinished cells ("cells") and the core-seconds they still need ("s"),
    each cell's as `cell_estimates` has it; and how many have no done cell of their
    configuration to go by ("unknown", not in "s")."""
    left: dict[str, dict] = {}
    for name, s in cell_estimates(out, cells, trained).items():
        env = left.setdefault(name_parts(name)[0], {"cells": 0, "s": 0.0, "unknown": 0})
        env["cells"] += 1
        if s is None:
            env["unknown"] += 1
        else:
            env["s"] += s
    return left
