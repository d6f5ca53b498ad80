"""Evaluation: `dtbench sweep-rtg`."""

from __future__ import annotations

from pathlib import Path

import typer

from dtbench.cli.common import app, check_seed, err, out, progress_bar, table
from dtbench.errors import UserError
from dtbench.evaluate.targets import HELP as TARGETS_HELP


@app.command("sweep-rtg")
def sweep_rtg(
    run: Path = typer.Argument(..., help="a run directory from `dtbench train`"),
    targets: str = typer.Option(None, help=TARGETS_HELP),
    episodes: int = typer.Option(10, help="episodes per target"),
    seed: int = typer.Option(0, help="episode e of every target resets with seed+e"),
    out_dir: Path = typer.Option(None, "--out", "-o", help="sweep directory [default: RUN/sweep]"),
    device: str = typer.Option("auto", help="auto, cpu or cuda"),
    precision: str = typer.Option(
        "auto", help="auto (bf16 weights on CUDA and AMX / AVX-512 BF16 CPUs), bf16 or fp32"
    ),
    no_bf16: bool = typer.Option(False, "--no-bf16", help="the same as --precision fp32"),
    max_steps: int = typer.Option(None, help="cap episodes below the env's 1000 steps"),
    checkpoint: int = typer.Option(
        None, help="sweep the weights kept at this training step (keep_checkpoints)"
    ),
    force: bool = typer.Option(False, "--force", help="replace an existing sweep directory"),
) -> None:
    """Evaluate a trained model across many target returns at once."""
    from dtbench.device import check_device_name
    from dtbench.evaluate.sweep import run_sweep
    from dtbench.evaluate.sweepdir import write_sweep
    from dtbench.fsutil import check_out_path
    from dtbench.models.config import model_label
    from dtbench.train.rundir import read_run

    check_seed(seed)
    check_device_name(device)
    if precision not in ("auto", "bf16", "fp32"):
        raise UserError(f"--precision must be auto, bf16 or fp32, got {precision!r}")
    bf16 = "off" if no_bf16 or precision == "fp32" else ("on" if precision == "bf16" else "auto")
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    if max_steps is not None and max_steps < 1:
        raise UserError("--max-steps must be >= 1")
    read_run(run)
    out_path = out_dir or Path(run) / ("sweep" if checkpoint is None else f"sweep-step{checkpoint}")
    check_out_path(out_path, force)
    with progress_bar() as progress:
        s = run_sweep(
            run,
            targets,
            episodes,
            seed=seed,
            device=device,
            bf16=bf16,
            max_steps=max_steps,
            progress=progress,
            step=checkpoint,
        )
    write_sweep(s, out_path, force=force)
    p = s.protocol
    rows = [
        [
            f"{r.target:.0f}",
            f"{r.target_normalized:.1f}",
            f"{r.return_mean:.1f} ± {r.return_std:.1f}",
            f"[{r.return_ci_low:.0f}, {r.return_ci_high:.0f}]",
            f"{r.normalized_mean:.1f}",
            f"{r.length_mean:.0f}",
        ]
        for r in s.table.itertuples()
    ]
    name = model_label(p["model"], p["context"], p.get("reads_history"))
    title = f"{name} on {p['env_id']} {p['dataset_level']} ({episodes} episodes per target)"
    cols = ["target", "norm.", "achieved", "95% CI", "normalized", "length"]
    out.print(table(title, cols, rows))
    err.print(f"wrote {out_path}/sweep.csv, sweep.json, sweep.md, episodes.csv")
