"""Training: `dtbench train`."""

from __future__ import annotations

from pathlib import Path

import typer

from dtbench.cli.common import app, check_seed, err, progress_bar
from dtbench.errors import UserError


@app.command()
def train(
    dataset: Path = typer.Argument(None, help="a dtbench dataset (not needed with --resume)"),
    config: Path = typer.Option(
        None,
        "--config",
        help="a TOML file of these flags (keys: dataset, model, preset, context, steps, seed, "
        "out, set = {...}, ...), or a run's run.json to re-launch its config; flags win",
    ),
    model: str = typer.Option(
        None,
        "--model",
        "-m",
        help="dt, ddt, bc, rvs, an installed plugin's name (dtbench models), or "
        "package.module:Name [default: dt]",
    ),
    preset: str = typer.Option(
        None, help="smoke (seconds), cpu (minutes), paper (published) [default: cpu]"
    ),
    context: int = typer.Option(None, "--context", "-K", help="context length K (1 = no history)"),
    steps: int = typer.Option(
        None, help="gradient steps [default: the preset's]; with --resume, raise it to extend"
    ),
    seed: int = typer.Option(None, help="seed of init, dropout and batches [default: 0]"),
    out_dir: Path = typer.Option(
        None, "--out", "-o", help="run directory [default: runs/ENV-LEVEL__VARIANT__seedS]"
    ),
    timestep_embedding: str = typer.Option(None, help="lookup or sinusoidal"),
    residual: str = typer.Option(None, help="plain or gated (GTrXL)"),
    layers: int = typer.Option(None, help="transformer layers"),
    heads: int = typer.Option(None, help="attention heads"),
    width: int = typer.Option(None, help="embedding width d_model"),
    dropout: float = typer.Option(None, help="dropout everywhere"),
    top_percent: float = typer.Option(None, help="train on the best X% of episodes (%BC)"),
    activation: str = typer.Option(None, help="gelu or relu (the DT paper's gym code)"),
    init: str = typer.Option(
        None, help="gpt2 (N(0, 0.02) everywhere) or reference (the DT paper's gym code)"
    ),
    head_layers: int = typer.Option(None, help="ddt/bc action head: 1 = linear (DT's), 2 = MLP"),
    rtg_clip: str = typer.Option(
        None, help="ddt: none, or data (clip the conditioning return to the data's range)"
    ),
    match_targets: int = typer.Option(
        None,
        help="exposure matching: batches of batch × K_REF / K segments (larger below K_REF, "
        "smaller above), so the run sees as many action targets a step as a K_REF run",
        metavar="K_REF",
    ),
    device: str = typer.Option(None, help="auto, cpu or cuda (may change on --resume)"),
    threads: int = typer.Option(None, help="torch CPU threads, 0 = all (may change on --resume)"),
    no_bf16: bool = typer.Option(
        False,
        "--no-bf16",
        help="train in fp32 (bf16 autocast is on by default on CUDA and AMX / AVX-512 BF16 CPUs)",
    ),
    overrides: list[str] = typer.Option(None, "--set", help="key=value config override"),
    tensorboard: Path = typer.Option(
        None, help="also log loss, lr and steps/s to this TensorBoard directory"
    ),
    resume: Path = typer.Option(None, help="continue the run in this directory"),
    force: bool = typer.Option(False, "--force", help="replace an existing run directory"),
) -> None:
    """Train a model (DT, DDT, BC, RvS, EDT or your own); the run directory holds all it needs
    to resume."""
    from dtbench.train.rundir import precisions
    from dtbench.train.trainer import resume_run, start_run

    check_seed(seed)
    flags = {
        "model": model,
        "preset": preset,
        "context": context,
        "steps": steps,
        "seed": seed,
        "timestep_embedding": timestep_embedding,
        "residual": residual,
        "layers": layers,
        "heads": heads,
        "width": width,
        "dropout": dropout,
        "top_percent": top_percent,
        "activation": activation,
        "init": init,
        "head_layers": head_layers,
        "rtg_clip": rtg_clip,
        "match_targets": match_targets,
        "device": device,
        "bf16": "off" if no_bf16 else None,
    }
    if tensorboard is not None:
        _tensorboard_writer_class()  # checked before any run directory is made
    if resume is not None:
        given = {k: v for k, v in flags.items() if v is not None}
        if config is not None or overrides or out_dir is not None or force:
            raise UserError("--resume takes no --config, --set, --out or --force")
        if dataset is not None:
            given["dataset"] = dataset
        changes = {k: given.pop(k) for k in ("steps", "device") if k in given}
        if threads is not None:
            changes["threads"] = threads
        given.pop("dataset", None)
        if given:
            raise UserError(
                f"--resume continues {resume} as it was configured: "
                f"{', '.join('--' + k.replace('_', '-') for k in given)} cannot change "
                "(that would be another run); a resume may set --steps (to extend), "
                "--device and --threads"
            )
        opened = resume_run(resume, dataset, changes)
        if opened is None:
            err.print(
                f"{resume} is finished: nothing to do (pass --steps above its steps to extend it)"
            )
            return
        tr, _ = opened
        err.print(f"resuming {resume} at step {tr.step}/{tr.cfg.steps}")
        change = (tr.meta.get("precision_changes") or [{}])[-1]
        if change.get("at_step") == tr.step:
            was, now = precisions(tr.meta)[-2], change["precision"]
            if change.get("bf16_kernels") == "emulated" and was == now:
                now += " on emulated bf16 matmuls (no bf16 hardware here)"
            err.print(
                f"warning: {resume} trained in {was} and goes on in {now} on this machine "
                "(recorded in run.json)"
            )
    else:
        tr = _start(dataset, config, flags, overrides or [], threads, out_dir, force, start_run)
    if tensorboard is not None:
        tr.tensorboard = _open_tensorboard(tensorboard)
    with progress_bar("loss {task.fields[loss]:.4f}", "{task.fields[sps]:.1f} steps/s") as bar:
        result = tr.train(bar)
    tr.finish(result)
    err.print(
        f"finished {tr.run}: {tr.step} steps, final loss {tr.meta['final_loss']:.4f}, "
        f"{result['steps_per_s']:.1f} steps/s"
    )


def _start(dataset, config, flags, overrides, threads, out_dir, force, start_run):
    from dtbench.data.format import load
    from dtbench.paths import default_run_dir
    from dtbench.train.launch import read_launch_file, resolve_launch, run_name

    file_flags, base = read_launch_file(config) if config is not None else ({}, None)
    merged = {**file_flags, **{k: v for k, v in flags.items() if v is not None}}
    dataset = dataset or merged.get("dataset")
    if dataset is None:
        raise UserError("give a DATASET to train on (or dataset = ... in --config), or --resume")
    info = load(Path(dataset))
    env = info.env
    extra = [*overrides, *([f"threads={threads}"] if threads is not None else [])]
    cfg = resolve_launch(merged, extra, env.obs_dim, env.act_dim, base)
    out = out_dir or merged.get("out")
    run = (
        Path(out)
        if out
        else default_run_dir(run_name(cfg, env.name, info.level, merged.get("preset")))
    )
    tr, _ = start_run(Path(dataset), cfg, run, force=force)
    err.print(
        f"training {cfg.model.model} ({tr.meta['parameters']:,} parameters) in {run} "
        f"on {tr.device}{' with bf16 autocast' if tr.bf16 else ''}"
    )
    return tr


def _tensorboard_writer_class():
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise UserError(
            "--tensorboard needs the tensorboard package: pip install 'dtbench[tensorboard]'"
        ) from None
    return SummaryWriter


def _open_tensorboard(path: Path):
    try:
        return _tensorboard_writer_class()(log_dir=str(path))
    except OSError as e:
        raise UserError(f"cannot write TensorBoard logs to {path}: {e.strerror or e}") from None
