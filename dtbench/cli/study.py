"""Studies: `dtbench study`."""

from __future__ import annotations

import re
import time
from pathlib import Path

import typer
from rich.console import Console

from dtbench.cli.common import app, err, out
from dtbench.errors import UserError


def parse_duration(text: str) -> float:
    """Seconds in a duration like 2h, 90m, 1h30m, 45s or 1.5h."""
    m = re.fullmatch(
        r"\s*(?:(\d+(?:\.\d+)?)h)?\s*(?:(\d+(?:\.\d+)?)m)?\s*(?:(\d+(?:\.\d+)?)s)?\s*", text
    )
    if not text.strip() or m is None or not any(m.groups()):
        raise UserError(f"--time-limit {text!r}: give a duration such as 2h, 90m or 1h30m")
    h, mi, sec = (float(g) if g else 0.0 for g in m.groups())
    seconds = 3600 * h + 60 * mi + sec
    if seconds <= 0:
        raise UserError(f"--time-limit {text!r}: must be more than zero")
    return seconds


def _cells_table(cells: dict[str, dict]):
    from rich.table import Table

    colors = {"done": "green", "failed": "red", "running": "yellow", "queued": "cyan"}
    table = Table(title="study cells")
    # the names say what a cell is: never cut them; the detail column wraps instead
    table.add_column("cell", no_wrap=True, min_width=max(map(len, cells), default=4))
    table.add_column("state", no_wrap=True)
    table.add_column("train s", justify="right", no_wrap=True)
    table.add_column("sweep s", justify="right", no_wrap=True)
    table.add_column("detail")
    for name, c in cells.items():
        st = c.get("status", "pending")
        done = st == "done"
        table.add_row(
            name,
            f"[{colors.get(st, 'white')}]{st}[/]",
            f"{c['train_s']:,.0f}" if done and "train_s" in c else "",
            f"{c['sweep_s']:,.0f}" if done and "sweep_s" in c else "",
            c.get("error", "") if st == "failed" else ("" if done else c.get("resumed", "")),
        )
    return table


def _note(message: str) -> None:
    """A study's one-line note (a skipped env or dataset), timestamped on stderr."""
    from dtbench.provenance import utc_now

    err.print(f"{utc_now()} {message}", soft_wrap=True)


def _cell_logger():
    """A study's `live` callback for a non-terminal stderr: a timestamped line per cell
    that reaches done or failed, and one line for the cells found trained and swept (they
    keep the record of the earlier run that made them, older than this one, or have none)."""
    from dtbench.provenance import utc_now

    seen: dict[str, str] | None = None
    started = utc_now()

    def log(cells: dict[str, dict]) -> None:
        nonlocal seen
        if seen is None:  # the state the study starts from: cells not run now keep theirs
            seen = {name: c.get("status", "pending") for name, c in cells.items()}
        skipped = [
            name
            for name, c in cells.items()
            if c.get("status") == "done"
            and seen.get(name) != "done"
            and (c.get("resumed") == "nothing to do" or c.get("updated_at", "") < started)
        ]
        if skipped:  # found trained and swept: one line, not one per cell
            which = skipped[0] if len(skipped) == 1 else f"{len(skipped)} cells"
            err.print(f"{utc_now()} done {which}: trained and swept before, nothing to do")
            seen.update(dict.fromkeys(skipped, "done"))
        for name, c in cells.items():
            st = c.get("status", "pending")
            if st in ("done", "failed") and seen.get(name) != st:
                if st == "done":
                    times = ", ".join(
                        f"{k} {c[k + '_s']:.0f} s" for k in ("train", "sweep") if c.get(k + "_s")
                    )
                    detail = f"{c.get('resumed', '')}" + (f" ({times})" if times else "")
                else:
                    detail = c.get("error", "")
                err.print(f"{utc_now()} {st} {name}: {detail}", soft_wrap=True)
            seen[name] = st

    return log


@app.command()
def study(
    name: str = typer.Argument(None, help="a shipped study (see --list) or a study .toml file"),
    executor: str = typer.Option("local", help="local (processes on this machine) or ray"),
    address: str = typer.Option(None, help="Ray cluster address [default: start a local Ray]"),
    out_dir: Path = typer.Option(
        None, "--out", "-o", help="study directory [default: studies/NAME]"
    ),
    list_: bool = typer.Option(False, "--list", help="list the shipped studies"),
    env: list[str] = typer.Option(
        None, help="run only this env's cells (repeatable); the others stay pending"
    ),
    dataset: list[str] = typer.Option(
        None,
        help="run only this dataset's cells (ENV-LEVEL, e.g. walker2d-medium-replay; "
        "repeatable; with --env, the cells that match both); the others stay pending",
    ),
    workers: int = typer.Option(
        None, help="cells at once (local executor) [default: cores / threads_per_cell]"
    ),
    status: bool = typer.Option(
        False, "--status", help="show the study directory's state and exit (runs nothing)"
    ),
    time_limit: str = typer.Option(
        None,
        "--time-limit",
        help="start no cell that would not finish within this time from now, going by the "
        "done cells of its configuration at today's pace (2h, 90m, 1h30m), and stop a started "
        "cell at a checkpoint once its own pace says it would not; the rest stay pending",
    ),
    fill: bool = typer.Option(
        False,
        "--fill",
        help="with --time-limit, where checkpoints outlive this run: a cell that cannot "
        "finish in time trains on to its last checkpoint before the limit, and a worker that "
        "no cell fits starts one anyway; the next run resumes them first",
    ),
    bf16: str = typer.Option(
        None,
        "--bf16",
        help="on or off: train and sweep this session's cells so, in place of their config's "
        "auto (an env made in bf16 going on where auto means fp32; the study still refuses a "
        "second precision in one env)",
    ),
    skip_refused: bool = typer.Option(
        False,
        "--skip-refused",
        help="run what this machine can add and skip the rest: an env whose cells would train "
        "here in another precision than its done cells, a dataset whose collection here is not "
        "its cells' data (recorded, so that this kind of machine skips it next time without "
        "collecting); each is named on stderr and its cells stay pending",
    ),
    report: bool = typer.Option(
        True,
        "--report/--no-report",
        help="write the study's report at the end (--no-report: a study run over many "
        "sessions, reported once with dtbench report)",
    ),
) -> None:
    """Run a grid end to end: datasets, training, sweeps, report; resumable."""
    from rich.live import Live

    from dtbench.paths import default_study_dir
    from dtbench.study.runner import run_study, select_cells
    from dtbench.study.spec import load_study, shipped_studies
    from dtbench.study.state import study_status

    if list_:
        for key, path in sorted(shipped_studies().items()):
            s = load_study(str(path))
            out.print(f"[bold]{key}[/] ({len(s.cells)} cells): {s.description}")
        return
    if name is None:
        raise UserError("give a study name or file (dtbench study --list shows the shipped ones)")
    if executor not in ("local", "ray"):
        raise UserError(f"unknown executor '{executor}': local or ray")
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    if fill and time_limit is None:
        raise UserError("--fill goes with --time-limit (it fills the time limit)")
    deadline = None if time_limit is None else time.time() + parse_duration(time_limit)
    s = load_study(name)
    chosen = {c.name for c in select_cells(s, env, dataset)}
    target = out_dir or default_study_dir(s.name)
    if status:
        st = study_status(target)
        # a file or pipe gets the table at its natural width, not cut to 80 columns
        (out if out.is_terminal else Console(width=240)).print(_cells_table(st["cells"]))
        counts = ", ".join(f"{v} {k}" for k, v in sorted(st["counts"].items()))
        lines = [f"{st['name']} in {target}: {counts}"]
        for key, d in st["datasets"].items():
            if "transitions" in d:
                lines.append(
                    f"dataset {key}: {d['transitions']:,} transitions, collected in "
                    f"{d['collect_s']:.0f} s"
                    + (f" on OpenBLAS's {d['blas_core']} kernels" if d.get("blas_core") else "")
                )
            for kind, r in d.get("refused_on", {}).items():  # --skip-refused skips these
                fp, cores = (r, "") if isinstance(r, str) else (r["fingerprint"], r["kernels"])
                on = f" (OpenBLAS kernels {', '.join(cores)})" if cores else ""
                lines.append(f"dataset {key}: collected on {kind}{on} as {fp[:20]}…, refused")
        for env, m in st["made_on"].items():  # one kind of machine per env (docs/studies.md)
            precs = ", ".join(f"{p} ({n})" for p, n in m["precision"].items())
            cpus = ", ".join(f"{c} ({n})" for c, n in m["cpu"].items())
            lines.append(f"{env} cells trained in {precs or 'not recorded'}; CPU: {cpus}")
        lines.append(
            f"done cells: training {st['train_s'] / 3600:.2f} h, sweeps "
            f"{st['sweep_s'] / 60:.1f} min (summed over cells)"
        )
        n_left = sum(v for k, v in st["counts"].items() if k != "done")
        if n_left:
            guess = f"≈ {st['left_s'] / 3600:.1f} core-hours" if st["left_s"] else "unknown"
            unk = st["left_unknown"]
            lines.append(
                f"left: {n_left} cells, {guess} (each from the done cells of its configuration, "
                "in its env where it has some, else scaled from the other envs"
                + (f"; {unk} with none done yet, not counted" if unk else "")
                + ")"
            )
            if len(st["left_by_env"]) > 1:  # each env on its kind of machine: plan them apart
                lines.append(
                    "left per env: "
                    + ", ".join(
                        f"{env} {e['cells']} cells"
                        + (f" ≈ {e['s'] / 3600:.1f} core-hours" if e["s"] else "")
                        + (f" ({e['unknown']} not counted)" if e["unknown"] else "")
                        for env, e in sorted(st["left_by_env"].items())
                    )
                )
            for mode, (s, pace) in sorted(st["left_here"].items()) if st["left_s"] else ():
                lines.append(  # the kinds a study meets differ 4x and more: plan on this one
                    f"on this kind of machine, {st['kind']}, in {mode or 'an unrecorded mode'}"
                    f": ≈ {s / 3600:.1f} core-hours (×{pace:.2f}: its done cells against "
                    "their configuration's others, in each env)"
                )
        lines.append(
            f"running now: {st['running']}"
            if st["running"]
            else "no study process runs here now; the same command without --status resumes it"
        )
        for line in lines:
            out.print(line, soft_wrap=True)
        return
    part = f" ({len(chosen)} of them now)" if len(chosen) < len(s.cells) else ""
    err.print(f"study {s.name}: {len(s.cells)} cells{part}, {len(s.datasets)} datasets -> {target}")
    if err.is_terminal:
        with Live(_cells_table({}), console=err, refresh_per_second=4, transient=False) as live:
            cells = run_study(
                s,
                target,
                executor,
                address,
                live=lambda c: live.update(_cells_table(c)),
                envs=env,
                datasets=dataset,
                workers=workers,
                deadline=deadline,
                report=report,
                bf16=bf16,
                fill=fill,
                skip_refused=skip_refused,
                note=_note,
            )
    else:  # a log file: one line per cell that finishes or fails, as it happens
        cells = run_study(
            s,
            target,
            executor,
            address,
            live=_cell_logger(),
            envs=env,
            datasets=dataset,
            workers=workers,
            deadline=deadline,
            report=report,
            bf16=bf16,
            fill=fill,
            skip_refused=skip_refused,
            note=_note,
        )
    # written under the study's lock by run_study; none when no cell has finished
    rep = target / "report" if report and (target / "report" / "report.md").is_file() else None
    # with a time limit, the cells it did not start stay pending: not failures
    skipped = [k for k in chosen if cells[k].get("skipped")]
    held = [
        k
        for k in chosen
        if deadline is not None and cells[k].get("status") == "pending" and k not in skipped
    ]
    failed = [
        k
        for k, c in cells.items()
        if k in chosen and c.get("status") != "done" and k not in held and k not in skipped
    ]
    if rep is not None:
        err.print(f"report: {rep / 'report.md'}")
    if held:
        stopped = sum("stopped_at" in cells[k] for k in held)
        err.print(
            f"time limit {time_limit}: {len(held) - stopped} cells not started"
            + (f", {stopped} stopped at a checkpoint" if stopped else "")
            + (
                " (none would finish in the time left; --fill: nor reach a checkpoint)"
                if fill
                else " (none would finish in the time left)"
            )
            + "; run the study again to go on"
        )
    if skipped:
        err.print(
            f"--skip-refused: {len(skipped)} cells skipped, which this machine cannot make "
            "(above); they stay pending for a machine of their kind"
        )
    for k in failed:
        err.print(f"[red]failed[/] {k}: {cells[k].get('error')}")
    done = sum(c.get("status") == "done" for c in cells.values())
    n = len(chosen)
    n_done = n - len(failed) - len(held) - len(skipped)
    err.print(f"{n_done}/{n} cells done ({done}/{len(cells)} in the study)")
    if failed:
        raise typer.Exit(1)
