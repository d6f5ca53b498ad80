"""Reports: `dtbench report`."""

from __future__ import annotations

from pathlib import Path

import typer

from dtbench.cli.common import app, err
from dtbench.errors import UserError


@app.command()
def report(
    inputs: list[Path] = typer.Argument(
        ...,
        help="run directories, sweep directories, or folders holding them (a study); a "
        "quoted glob pattern ('runs/walker2d-*') is expanded here",
    ),
    out_dir: Path = typer.Option(Path("report"), "--out", "-o", help="report directory"),
    bootstrap: int = typer.Option(300, help="bootstrap resamples for each boundary's CI"),
    score_at: str = typer.Option(
        None,
        help="the headline score's target: paper (the DT paper's high target), paper-low, "
        "data-best, best (chosen after the fact), or a target (normalized, or raw:N) "
        "[default: paper when swept, else the highest target]",
    ),
    force: bool = typer.Option(False, "--force", help="replace an existing report directory"),
) -> None:
    """Boundaries, comparison tables and plots: report.md, report.html, tables/, figures/."""
    from dtbench.fsutil import check_out_path
    from dtbench.report import build, write_report

    check_out_path(out_dir, force)
    if bootstrap < 10:
        raise UserError("--bootstrap must be >= 10")
    r = build(list(inputs), n_boot=bootstrap, score_at=score_at)
    write_report(r, out_dir, force=force)
    for path, why in r.skipped:
        err.print(f"skipped {path}: {why}")
    err.print(f"wrote {out_dir}/report.md, report.html, tables/, figures/ ({len(r.curves)} curves)")
