"""What every command group shares: the app, the consoles, progress bars, small renderers."""

from __future__ import annotations

import sys

import typer
from rich.console import Console

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts hold literal [brackets]
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Benchmark Decision Transformer-style policies on D4RL-style MuJoCo datasets.",
)


def _console(stderr: bool) -> Console:
    # a file or a pipe gets lines at their natural length, not cut or wrapped at 80 columns;
    # the stream itself is looked up at each write (tests swap sys.stdout)
    tty = (sys.stderr if stderr else sys.stdout).isatty()
    return Console(stderr=stderr, soft_wrap=True, emoji=False, width=None if tty else 240)


out = _console(stderr=False)
err = _console(stderr=True)


def sub_app(help_text: str) -> typer.Typer:
    return typer.Typer(
        no_args_is_help=True,
        rich_markup_mode=None,
        context_settings={"help_option_names": ["-h", "--help"]},
        help=help_text,
    )


def progress_bar(*fields: str):
    """A rich progress bar on stderr; `fields` are extra text columns (rich format strings)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn()]
    columns += [TextColumn(f) for f in fields]
    columns += [TimeElapsedColumn()] + ([] if fields else [TimeRemainingColumn()])
    return Progress(*columns, console=err, transient=False)


def table(title: str, columns: list[str], rows: list[list[str]], justify: str = "right"):
    """A rich table with every column justified alike."""
    from rich.table import Table

    t = Table(title=title)
    for col in columns:
        t.add_column(col, justify=justify)
    for r in rows:
        t.add_row(*r)
    return t


def check_seed(seed: int | None, flag: str = "--seed") -> int | None:
    from dtbench.errors import UserError

    if seed is not None and seed < 0:
        raise UserError(f"{flag} must be >= 0, got {seed}")
    return seed
