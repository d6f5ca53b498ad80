"""The `dtbench` command line: thin commands that parse, call a module, and print.

One module per command group (data, train, evaluate, report, study, behavior, bench);
the shared consoles, progress bars and renderers are in common.py.
"""

from __future__ import annotations

import signal
import sys

import typer
from rich.markup import escape

from dtbench.cli import behavior, bench, data, evaluate, models, report, study, train  # noqa: F401
from dtbench.cli.common import app, err
from dtbench.errors import UserError
from dtbench.fsutil import REFUSALS as _REFUSALS


def _version(value: bool) -> None:
    if value:
        from dtbench import __version__

        print(f"dtbench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="print the version and exit"
    ),
) -> None:
    """Benchmark Decision Transformer-style policies on D4RL-style MuJoCo datasets."""


def _sigterm(signum, frame):  # noqa: ARG001
    # SystemExit unwinds through the write-then-rename guards, so nothing half-written stays.
    sys.exit(128 + signum)


def main() -> None:
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        app()  # standalone: click prints usage errors itself and exits 2
    except UserError as e:
        err.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False)
        sys.exit(2)
    except OSError as e:
        if e.errno not in _REFUSALS:
            raise
        # a file system that refuses a read or write outside the atomic writer
        err.print(f"[bold red]error:[/] {escape(str(e.filename))}: {e.strerror}", highlight=False)
        sys.exit(2)
