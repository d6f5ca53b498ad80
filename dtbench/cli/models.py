"""Models: `dtbench models` and `dtbench check-model`."""

from __future__ import annotations

import json

import typer

from dtbench.cli.common import app, err, out, table
from dtbench.errors import UserError


@app.command("models")
def models_cmd(as_json: bool = typer.Option(False, "--json", help="print one JSON list")) -> None:
    """Every model dtbench can train, with where it comes from."""
    from dtbench.models.registry import listing

    rows = [m.to_dict() for m in listing()]
    if as_json:
        print(json.dumps(rows, indent=2))
        return
    cells = [
        [
            r["name"],
            r["source"],
            f"{r.get('package', '')} {r.get('version', '')}".strip(),
            r["target"],
        ]
        for r in rows
    ]
    out.print(table("models", ["name", "source", "package", "class"], cells, justify="left"))


@app.command("check-model")
def check_model(
    name: str = typer.Argument(..., help="a built-in, an entry point, or package.module:Name"),
    options: str = typer.Option(None, help="the model's own settings, as a JSON object"),
) -> None:
    """Run the model-interface checks on a tiny synthetic batch (seconds)."""
    from dtbench.models.check import run_checks
    from dtbench.models.registry import resolve

    resolve(name)
    opts = {}
    if options:
        try:
            opts = json.loads(options)
        except json.JSONDecodeError as e:
            raise UserError(f"--options is not JSON: {e}") from None
        if not isinstance(opts, dict):
            raise UserError("--options must be a JSON object")
    results = run_checks(name, opts)
    for label, ok, detail in results:
        err.print(f"{'ok  ' if ok else 'FAIL'} {label}" + ("" if ok else f": {detail}"))
    failed = [r for r in results if not r[1]]
    if failed:
        raise UserError(f"model '{name}' fails the check '{failed[0][0]}': {failed[0][2]}")
    err.print(f"model '{name}' passes all {len(results)} checks")
