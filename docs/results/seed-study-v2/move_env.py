"""Take one env's cells out of the grid, so that the study makes them again on another kind
of machine (README.md, "If an env's kind of machine does not come back"):

    python docs/results/seed-study-v2/move_env.py GRID_DIR ENV DEST_DIR [--keep LEVEL]...

Every run of ENV under GRID_DIR/runs/ moves, unchanged, to DEST_DIR/runs/; DEST_DIR/study.json
keeps their study.json entries and ENV's dataset records (what they cost, where their data
were collected), so that walltimes.py can still table them. In GRID_DIR/study.json those
cells go back to plain pending and ENV's dataset records go: the next `dtbench study --env
ENV` collects ENV's data on its own machine and trains every cell from step 0. Refused, with
nothing changed, while a study runs in GRID_DIR, for an env with no cell there, or where
DEST_DIR already holds a run of the same name. Both study.json files are written whole and
renamed into place before any run moves, so a run stopped half-way is finished by running it
again. It prints the `git add` that records the move. `--keep LEVEL` (repeatable) leaves
that level's cells and dataset record in the grid: a level whose data are the same on every
machine (medium-replay, cut from a shipped buffer) and whose cells are already at the
precision of the machine the env moves to (README.md, "Medium-replay in bf16 on any
machine").
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from dtbench.errors import UserError
from dtbench.fsutil import read_json, write_json
from dtbench.study.spec import name_parts
from dtbench.study.state import STATE, lock_holder


class Refused(Exception):
    pass


def _level(name: str, env: str) -> str:
    """The level of a cell ("hopper-medium-replay__dt__seed0") or of a dataset key."""
    return name.split("__")[0][len(env) + 1 :]


def move(grid: Path, env: str, dest: Path, keep: tuple[str, ...] = ()) -> list[str]:
    """Moves ENV's cells but those of the levels in `keep`; returns the names of the runs
    moved."""
    path = grid / STATE
    if not path.is_file():
        raise Refused(f"no study in {grid} (it has no {STATE})")
    if (holder := lock_holder(grid)) is not None:
        raise Refused(f"{grid} is in use by a study ({holder}); stop it first")
    doc = read_json(path)
    names = [n for n in doc.get("cells", {}) if name_parts(n)[0] == env]
    if unknown := sorted(set(keep) - {_level(n, env) for n in names}):
        raise Refused(f"--keep {unknown[0]}: no {env} cell of that level in {grid}")
    names = [n for n in names if _level(n, env) not in keep]
    if not names:
        envs = sorted({name_parts(n)[0] for n in doc.get("cells", {})})
        raise Refused(f"no {env} cell in {grid} (its envs: {', '.join(envs) or 'none'})")
    runs = [n for n in names if (grid / "runs" / n).is_dir()]
    clash = [n for n in runs if (dest / "runs" / n).exists()]
    if clash:
        raise Refused(f"{dest / 'runs' / clash[0]} exists; nothing moved")
    kept_path = dest / STATE
    kept = read_json(kept_path) if kept_path.is_file() else {}
    kept_cells = kept.get("cells", {})
    for n in names:  # what was made; a cell that never ran, or one a stopped move already
        c = doc["cells"][n]  # reset (its record is in DEST), has nothing to add
        if c != {"status": "pending"} or (n in runs and n not in kept_cells):
            kept_cells[n] = c
    keys = [
        k for k in doc.get("datasets", {}) if name_parts(k)[0] == env and _level(k, env) not in keep
    ]
    kept_data = {**kept.get("datasets", {}), **{k: doc["datasets"][k] for k in keys}}
    dest.mkdir(parents=True, exist_ok=True)
    write_json(
        kept_path,
        {
            "name": doc.get("name"),
            "moved_from": str(grid),
            "datasets": kept_data,
            "cells": kept_cells,
        },
    )
    for n in names:
        doc["cells"][n] = {"status": "pending"}
    for k in keys:
        del doc["datasets"][k]
    write_json(path, doc)
    (dest / "runs").mkdir(exist_ok=True)
    for n in runs:
        shutil.move(grid / "runs" / n, dest / "runs" / n)
    return runs


def main(args: list[str]) -> int:
    keep: list[str] = []
    while "--keep" in args:
        i = args.index("--keep")
        keep += args[i + 1 : i + 2]
        args = args[:i] + args[i + 2 :] if i + 1 < len(args) else []
    if len(args) != 3:
        print("usage: move_env.py GRID_DIR ENV DEST_DIR [--keep LEVEL]...", file=sys.stderr)
        return 2
    grid, env, dest = Path(args[0]), args[1], Path(args[2])
    try:
        runs = move(grid, env, dest, tuple(keep))
    except (Refused, UserError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"moved {len(runs)} {env} runs to {dest / 'runs'}; their cells are pending in {grid}")
    print(f"record it: git add -A -- {grid / STATE} {dest} '{grid / 'runs'}/{env}-*'")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
