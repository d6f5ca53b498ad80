"""Measured wall times of seed-study-v2, per stage, env and configuration, from its records.

    python docs/results/seed-study-v2/walltimes.py [STUDY_DIR ...] [--out FILE]

A STUDY_DIR is a study's output directory (default: budget/, precision/ and grid/ beside
this file, and the folders move_env.py filled, once there). For each, every done cell's
training and sweep seconds (study.json; a cell resumed from a checkpoint counts its whole
training, over every session) and the precision and CPU it trained in (its run.json) are
tabled per env and configuration (the cell name less its dataset and seed), with each
dataset's collection time and, for a study not yet finished, the core-hours its cells still
need as `dtbench study --status` estimates them. Cells ran two at a time on a 2-core
machine, one core each, so a cell's seconds are core-seconds. With --out the tables go to
FILE (written whole, then renamed into place), else to stdout.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
from collections import Counter
from pathlib import Path

from dtbench.study.consistency import cpu_label, run_precisions
from dtbench.study.spec import name_parts
from dtbench.study.state import cell_estimates
from dtbench.train.rundir import bf16_kernels_of

HERE = Path(__file__).parent
DEFAULT = [HERE / "budget", HERE / "precision", HERE / "grid"]
MOVED = [HERE / "walker2d-avx2", HERE / "hopper-amx"]  # cells taken out by move_env.py


def machine(run: Path) -> str:
    """'PRECISION on CPU (family/model, ISA)' of a run, as `dtbench study --status` names
    them: the precision from run.json, or from its sweeps for a run made before run.json
    recorded it; bf16 on emulated matmuls (a CPU without bf16 hardware) says so."""
    try:
        meta = json.loads((run / "run.json").read_text())
    except (OSError, ValueError):
        return "no run.json"
    cpu = cpu_label(meta, missing="a CPU not recorded")
    emulated = " (emulated bf16 matmuls)" if "emulated" in bf16_kernels_of(meta) else ""
    precs = " + ".join(run_precisions(run, meta)) or "precision not recorded"
    return f"{precs}{emulated} on {cpu}"


def spread(xs: list[float]) -> str:
    med = statistics.median(xs)
    return f"{med:,.0f}" if len(xs) == 1 else f"{med:,.0f} ({min(xs):,.0f}–{max(xs):,.0f})"


def tables(out: Path) -> str:
    doc = json.loads((out / "study.json").read_text())
    cells = doc["cells"]
    done: dict[tuple[str, str], list[str]] = {}
    for name, c in cells.items():
        if c.get("status") == "done" and c.get("train_s"):
            done.setdefault(name_parts(name), []).append(name)
    lines = [
        f"## `{out.name}/` ({doc.get('name', '?')}): {sum(map(len, done.values()))} of "
        f"{len(cells)} cells done",
        "",
        "| env | configuration | done | precision and CPU | training s, median (range) "
        "| sweeps s, median (range) | core-hours |",
        "|---|---|--:|---|--:|--:|--:|",
    ]
    per_env: Counter = Counter()
    for (env, config), names in sorted(done.items()):
        train = [cells[n]["train_s"] for n in names]
        sweep = [cells[n].get("sweep_s", 0.0) for n in names]
        kinds = Counter(machine(out / "runs" / n) for n in names)
        where = "; ".join(f"{k} ({v})" if len(kinds) > 1 else k for k, v in kinds.items())
        hours = (sum(train) + sum(sweep)) / 3600
        per_env[env] += hours
        lines.append(
            f"| {env} | {config} | {len(names)} | {where} | {spread(train)} | {spread(sweep)} "
            f"| {hours:.1f} |"
        )
    left: Counter = Counter()
    unknown: Counter = Counter()
    for name, s in cell_estimates(out, cells).items():
        env = name_parts(name)[0]
        if s is None:
            unknown[env] += 1
        else:
            left[env] += s / 3600
    pending = Counter(name_parts(n)[0] for n, c in cells.items() if c.get("status") != "done")
    lines += ["", "| env | core-hours done | cells left | core-hours left (estimated) |"]
    lines.append("|---|--:|--:|--:|")
    for env in sorted(set(per_env) | set(pending)):
        est = f"{left[env]:.1f}" + (f" + {unknown[env]} cells unknown" if unknown[env] else "")
        lines.append(f"| {env} | {per_env[env]:.1f} | {pending[env]} | {est} |")
    data = doc.get("datasets", {})
    if data:
        lines += ["", "| dataset | transitions | collected in (s, the last collection) |"]
        lines.append("|---|--:|--:|")
        for name, d in sorted(data.items()):
            lines.append(f"| {name} | {d.get('transitions', 0):,} | {d.get('collect_s', 0):,.1f} |")
    return "\n".join(lines)


def main(args: list[str]) -> int:
    target = None
    if "--out" in args:
        i = args.index("--out")
        if i + 1 >= len(args):
            print("walltimes.py: --out needs a file", file=sys.stderr)
            return 2
        target = Path(args[i + 1])
        args = args[:i] + args[i + 2 :]
    dirs = [Path(a) for a in args] or DEFAULT + [d for d in MOVED if (d / "study.json").is_file()]
    for d in dirs:
        if not (d / "study.json").is_file():
            print(f"walltimes.py: {d} holds no study.json", file=sys.stderr)
            return 2
    text = "# seed-study-v2: measured wall times\n\n" + (
        "Written by `python docs/results/seed-study-v2/walltimes.py"
        f"{''.join(' ' + a for a in args)} --out ...` from the studies' records: "
        "core-seconds (one core a cell, two cells side by side).\n\n"
    )
    text += "\n\n".join(tables(d) for d in dirs) + "\n"
    if target is None:
        sys.stdout.write(text)
        return 0
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, target)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
