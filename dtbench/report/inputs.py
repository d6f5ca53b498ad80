"""Gather the inputs of a report: runs, sweep directories, or folders holding them."""

from __future__ import annotations

import glob
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from dtbench.errors import UserError
from dtbench.evaluate.sweepdir import Sweep, read_sweep
from dtbench.train.rundir import read_metrics

VARIANT_KEYS = ("model", "context", "timestep_embedding", "residual")


@dataclass
class Item:
    """One trained model with its sweep (and its training metrics, when the run is found)."""

    sweep: Sweep
    run_meta: dict[str, Any] | None
    metrics: pd.DataFrame | None
    source: str

    @property
    def p(self) -> dict[str, Any]:
        return self.sweep.protocol

    @property
    def dataset_key(self) -> tuple[str, str, str]:
        return (self.p["env_id"], self.p["dataset_level"], self.p["dataset_fingerprint"])

    @property
    def variant(self) -> tuple:
        return tuple(self.p[k] for k in VARIANT_KEYS)


@dataclass
class Inputs:
    items: list[Item] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (path, why)


def _read_metrics(run: Path) -> pd.DataFrame | None:
    rows = read_metrics(run)
    return pd.DataFrame(rows) if rows else None


def _run_of(sweep: Sweep, hint: Path | None) -> tuple[dict | None, pd.DataFrame | None]:
    for run in (hint, Path(sweep.protocol.get("run", ""))):
        if run is not None and (run / "run.json").is_file():
            return json.loads((run / "run.json").read_text()), _read_metrics(run)
    return None, None


def _dirs_holding(root: Path, name: str) -> list[Path]:
    """Every folder under root (root too) that holds a file `name`, following links to
    folders (a study's runs gathered by symlink), each real folder once so a cycle ends."""
    found, seen = [], set()
    for d, subdirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(d)
        if real in seen:
            subdirs.clear()
            continue
        seen.add(real)
        if name in files:
            found.append(Path(d))
    return sorted(found)


def _expand(paths: list[Path]) -> list[Path]:
    """Each path as given, or, if it does not exist and holds a glob pattern (`*`, `?`,
    `[`), the paths it matches, sorted: a quoted pattern keeps the report's command short
    (`dtbench report 'grid/runs/walker2d-*'`)."""
    out = []
    for p in map(Path, paths):
        if p.exists() or not any(c in str(p) for c in "*?["):
            out.append(p)
            continue
        matches = sorted(glob.glob(str(p)))
        if not matches:
            raise UserError(f"{p} matches nothing")
        out += map(Path, matches)
    return out


def collect_inputs(paths: list[Path]) -> Inputs:
    """Each path (or glob pattern): a run directory (its `sweep/` and its kept checkpoints'
    sweeps), a sweep directory, or a folder searched for sweeps (a study). Runs without a
    sweep are listed as skipped."""
    if not paths:
        raise UserError("give at least one run, sweep or study directory")
    found = Inputs()
    seen: dict[str, str] = {}

    def add(sweep_dir: Path, run_hint: Path | None, source: str) -> None:
        s = read_sweep(sweep_dir)
        # one sweep per run and weights: a run's kept checkpoints are sweeps of their own
        key = f"{Path(s.protocol.get('run', sweep_dir))}|{s.protocol.get('checkpoint')}"
        if key in seen:
            found.skipped.append((source, f"same run as {seen[key]}"))
            return
        seen[key] = source
        meta, metrics = _run_of(s, run_hint)
        found.items.append(Item(s, meta, metrics, source))

    for p in _expand(paths):
        if not p.exists():
            raise UserError(f"{p} does not exist")
        if (p / "sweep.json").is_file() or p.name == "sweep.json":
            add(p, None, str(p))
        elif (p / "run.json").is_file():
            # its final weights' sweep and its kept checkpoints' (`sweep-step3000`, …), as
            # when a folder holding the run is given
            sweeps = _dirs_holding(p, "sweep.json")
            if not sweeps:
                found.skipped.append((str(p), f"no sweep: run `dtbench sweep-rtg {p}` first"))
            for s in sweeps:
                add(s, p, str(s))
        elif p.is_dir():
            sweeps = _dirs_holding(p, "sweep.json")
            runs = _dirs_holding(p, "run.json")
            for run in runs:
                if not any(s.is_relative_to(run) for s in sweeps):
                    found.skipped.append((str(run), "no sweep"))
            for s in sweeps:
                parent = s.parent if (s.parent / "run.json").is_file() else None
                add(s, parent, str(s))
            if not sweeps and not runs:
                raise UserError(f"{p} holds no runs or sweeps")
        else:
            raise UserError(f"{p} is neither a run, a sweep nor a directory of them")
    if not found.items:
        why = "; ".join(f"{a}: {b}" for a, b in found.skipped) or "nothing found"
        raise UserError(f"no sweeps to report ({why})")
    return found
