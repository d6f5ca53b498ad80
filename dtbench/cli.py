"""The `dtbench` command line: thin commands that parse, call a module, and print."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import typer
from rich.console import Console

from dtbench.errors import UserError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts hold literal [brackets]
    help="Benchmark Decision Transformer-style policies on D4RL-style MuJoCo datasets.",
)
out = Console()
err = Console(stderr=True)


def data_home() -> Path:
    """Where datasets go when --out is not given: $DTBENCH_HOME/datasets (~/.dtbench)."""
    return Path(os.environ.get("DTBENCH_HOME", Path.home() / ".dtbench")) / "datasets"


def default_dataset_path(env_name: str, level: str) -> Path:
    return data_home() / f"{env_name}-{level}-v5.hdf5"


def progress_bar():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=False,
    )


@app.command()
def collect(
    env: str = typer.Argument(..., help="hopper, halfcheetah, walker2d (or a Gymnasium id)"),
    level: str = typer.Argument(..., help="random, medium, medium-replay, medium-expert, expert"),
    transitions: int = typer.Option(
        None,
        "--transitions",
        "-n",
        help="transitions to keep [default: 1M; medium-expert 2M; medium-replay all]",
    ),
    seed: int = typer.Option(0, help="seed of resets and actions; the same seed, the same data"),
    out_path: Path = typer.Option(
        None, "--out", "-o", help="output file [default: $DTBENCH_HOME/datasets/ENV-LEVEL-v5.hdf5]"
    ),
    num_envs: int = typer.Option(8, "--num-envs", help="parallel sub-envs in the vector env"),
    learner: Path = typer.Option(
        None,
        help="medium-replay: read this learner directory's replay buffer "
        "[default: the shipped datasets/policies/ENV/replay.hdf5]",
    ),
    retrain: bool = typer.Option(
        False,
        "--retrain",
        help="retrain the behaviour policies from "
        "scratch with the recipe (hours) instead of the shipped ones",
    ),
    force: bool = typer.Option(False, "--force", help="replace an existing output file"),
) -> None:
    """Build a D4RL-style dataset by rolling out a behaviour policy."""
    from dtbench.behavior.levels import build_dataset, default_transitions
    from dtbench.data.format import save
    from dtbench.envs import check_level, get_env
    from dtbench.fsutil import check_out_path

    info = get_env(env)
    check_level(level)
    n = default_transitions(level) if transitions is None else transitions
    if n is not None and n <= 0:
        raise UserError(f"--transitions must be positive, got {n}")
    if num_envs <= 0:
        raise UserError(f"--num-envs must be positive, got {num_envs}")
    path = out_path or default_dataset_path(info.name, level)
    check_out_path(path, force)
    if retrain and level != "random":
        learner = _retrain(info, seed)
    with progress_bar() as progress:
        t = build_dataset(
            info, level, n, seed=seed, num_envs=num_envs, progress=progress, learner_dir=learner
        )
    save(t, path)
    err.print(
        f"wrote {path}: {t.num_transitions} transitions, {t.num_episodes} episodes, "
        f"mean return {t.episode_returns.mean():.1f}"
    )


def _retrain(info, seed: int) -> Path:
    """Run the behaviour recipe from scratch into $DTBENCH_HOME, select its policies there and
    point this process at them. Resumable: a second run continues the same training."""
    from dtbench.behavior.learner import train_group
    from dtbench.behavior.sac import SACRecipe
    from dtbench.behavior.shipped import select_policies

    home = data_home().parent
    work = home / "behavior" / f"{info.name}-seed{seed}-retrain"
    with progress_bar() as progress:
        train_group([info], [work], SACRecipe(seed=seed), progress)
    out = home / "policies"
    select_policies(info, work, out / info.name)
    os.environ["DTBENCH_POLICIES"] = str(out)
    return work


@app.command()
def inspect(
    path: Path = typer.Argument(..., help="a dtbench dataset (.hdf5)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Show what a dataset holds: env, level, episodes, returns, normalized scores, provenance."""
    from dtbench.data.format import load, summary

    s = summary(load(path))
    if as_json:
        print(json.dumps(s, indent=2))
        return
    from rich.table import Table

    table = Table(title=str(path), show_header=False)
    table.add_column(style="bold")
    table.add_column()
    rows = [
        ("env", f"{s['env']} ({s['env_id']})"),
        ("level", s["level"]),
        ("transitions", f"{s['transitions']:,}"),
        ("episodes", f"{s['episodes']:,} ({s['terminals']} terminal, {s['timeouts']} timeout)"),
        ("episode length", f"{s['episode_length_mean']:.1f} mean"),
        (
            "return",
            f"{s['return_mean']:.1f} ± {s['return_std']:.1f} "
            f"[{s['return_min']:.1f}, {s['return_max']:.1f}]",
        ),
        (
            "normalized",
            f"{s['normalized_return_mean']:.1f} mean, "
            f"{s['normalized_return_max']:.1f} best (D4RL refs "
            f"{s['ref_min']:.1f} / {s['ref_max']:.1f})",
        ),
        ("dims", f"obs {s['obs_dim']}, action {s['act_dim']}"),
    ]
    for k, v in s["provenance"].items():
        if k != "package_versions":
            rows.append((k, json.dumps(v) if isinstance(v, dict | list) else str(v)))
    pv = s["provenance"].get("package_versions")
    if isinstance(pv, dict):
        rows.append(("packages", ", ".join(f"{k} {v}" for k, v in pv.items())))
    for k, v in rows:
        table.add_row(k, v)
    out.print(table)


@app.command("import")
def import_(
    source: str = typer.Argument(
        ...,
        help="a D4RL-layout .hdf5 file, a Minari dataset "
        "directory, or a Minari id under MINARI_DATASETS_PATH",
    ),
    out_path: Path = typer.Option(
        None, "--out", "-o", help="output file [default: $DTBENCH_HOME/datasets/ENV-LEVEL-v5.hdf5]"
    ),
    env: str = typer.Option(None, help="the env, when the source does not say"),
    level: str = typer.Option(None, help="the level, when the source's name does not say"),
    force: bool = typer.Option(False, "--force", help="replace an existing output file"),
) -> None:
    """Read a D4RL-layout HDF5 file or a Minari dataset into dtbench's format."""
    from dtbench.data.format import save
    from dtbench.data.interop import import_any
    from dtbench.fsutil import check_out_path

    if out_path is not None:
        check_out_path(out_path, force)
    t = import_any(source, env, level)
    path = out_path or default_dataset_path(t.env.name, t.level)
    check_out_path(path, force)
    save(t, path)
    err.print(f"wrote {path}: {t.num_transitions} transitions, {t.num_episodes} episodes")


@app.command()
def export(
    path: Path = typer.Argument(..., help="a dtbench dataset (.hdf5)"),
    fmt: str = typer.Option(..., "--format", help="minari"),
    out_dir: Path = typer.Option(
        None, "--out", "-o", help="dataset directory [default: under MINARI_DATASETS_PATH]"
    ),
    dataset_id: str = typer.Option(None, "--dataset-id", help="[default: dtbench/ENV/LEVEL-v0]"),
    force: bool = typer.Option(False, "--force", help="replace an existing output directory"),
) -> None:
    """Write a dataset in another format (Minari: metadata.json + main_data.hdf5)."""
    from dtbench.data.format import load
    from dtbench.data.interop import default_minari_id, export_minari
    from dtbench.fsutil import check_out_path

    if fmt != "minari":
        raise UserError(f"unknown export format '{fmt}': the only one is 'minari'")
    t = load(path)
    dsid = dataset_id or default_minari_id(t)
    if out_dir is None:
        from minari.storage.datasets_root_dir import get_dataset_path

        out_dir = Path(get_dataset_path(dsid))
    check_out_path(out_dir, force)
    export_minari(t, out_dir, dsid)
    err.print(f"wrote Minari dataset '{dsid}' to {out_dir}")


def train_progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.4f}"),
        TextColumn("{task.fields[sps]:.1f} steps/s"),
        TimeElapsedColumn(),
        console=err,
    )


@app.command()
def train(
    dataset: Path = typer.Argument(None, help="a dtbench dataset (not needed with --resume)"),
    model: str = typer.Option("dt", "--model", "-m", help="dt, ddt or bc"),
    preset: str = typer.Option("cpu", help="smoke (seconds), cpu (minutes), paper (published)"),
    context: int = typer.Option(None, "--context", "-K", help="context length K (1 = no history)"),
    steps: int = typer.Option(None, help="gradient steps [default: the preset's]"),
    seed: int = typer.Option(0, help="seed of init, dropout and batches"),
    out_dir: Path = typer.Option(None, "--out", "-o", help="run directory [default: runs/NAME]"),
    timestep_embedding: str = typer.Option(None, help="lookup or sinusoidal"),
    residual: str = typer.Option(None, help="plain or gated (GTrXL)"),
    layers: int = typer.Option(None, help="transformer layers"),
    heads: int = typer.Option(None, help="attention heads"),
    width: int = typer.Option(None, help="embedding width d_model"),
    dropout: float = typer.Option(None, help="dropout everywhere"),
    top_percent: float = typer.Option(None, help="train on the best X% of episodes (%BC)"),
    device: str = typer.Option(None, help="auto, cpu or cuda"),
    no_bf16: bool = typer.Option(
        False,
        "--no-bf16",
        help="train in fp32 (bf16 autocast is on by default on AMX CPUs and CUDA)",
    ),
    overrides: list[str] = typer.Option(None, "--set", help="key=value config override"),
    resume: Path = typer.Option(None, help="continue the run in this directory"),
    force: bool = typer.Option(False, "--force", help="replace an existing run directory"),
) -> None:
    """Train DT, DDT or BC on a dataset; the run directory holds all it needs to resume."""
    from dtbench.data.format import load
    from dtbench.train.config import parse_overrides, resolve_config
    from dtbench.train.trainer import resume_run, start_run

    if resume is not None:
        tr, _ = resume_run(resume, dataset)
        err.print(f"resuming {resume} at step {tr.step}/{tr.cfg.steps}")
    else:
        if dataset is None:
            raise UserError("give a DATASET to train on, or --resume RUN")
        info = load(dataset)
        flags = {
            "context": context,
            "steps": steps,
            "timestep_embedding": timestep_embedding,
            "residual": residual,
            "n_layer": layers,
            "n_head": heads,
            "d_model": width,
            "dropout": dropout,
            "top_percent": top_percent,
            "device": device,
        }
        kv = {k: v for k, v in flags.items() if v is not None}
        kv["seed"] = seed
        if no_bf16:
            kv["bf16"] = "off"
        kv.update(parse_overrides(overrides or []))
        env = info.env
        cfg = resolve_config(preset, model, env.obs_dim, env.act_dim, kv)
        run = out_dir or Path("runs") / (
            f"{env.name}-{info.level}__{cfg.model.model}_K{cfg.model.context}__seed{cfg.seed}"
        )
        tr, _ = start_run(dataset, cfg, run, force=force)
        err.print(
            f"training {cfg.model.model} ({tr.meta['parameters']:,} parameters) in {run} "
            f"on {tr.device}{' with bf16 autocast' if tr.bf16 else ''}"
        )
    with train_progress() as progress:
        result = tr.train(progress)
    tr.finish(result)
    err.print(
        f"finished {tr.run}: {tr.step} steps, final loss {tr.meta['final_loss']:.4f}, "
        f"{result['steps_per_s']:.1f} steps/s"
    )


@app.command("sweep-rtg")
def sweep_rtg(
    run: Path = typer.Argument(..., help="a run directory from `dtbench train`"),
    targets: str = typer.Option(
        None,
        help="returns like 3600,1800, or a normalized range start:stop:count like "
        "0:1.2:13 [default: 10 from the dataset's lowest to 1.2× its best, + DT's targets]",
    ),
    episodes: int = typer.Option(10, help="episodes per target"),
    seed: int = typer.Option(0, help="episode e of every target resets with seed+e"),
    out_dir: Path = typer.Option(None, "--out", "-o", help="sweep directory [default: RUN/sweep]"),
    device: str = typer.Option("auto", help="auto, cpu or cuda"),
    no_bf16: bool = typer.Option(False, "--no-bf16", help="evaluate in fp32"),
    max_steps: int = typer.Option(None, help="cap episodes below the env's 1000 steps"),
    force: bool = typer.Option(False, "--force", help="replace an existing sweep directory"),
) -> None:
    """Evaluate a trained model across many target returns at once."""
    from dtbench.evaluate.sweep import run_sweep, write_sweep
    from dtbench.fsutil import check_out_path
    from dtbench.train.rundir import read_run

    read_run(run)
    out_path = out_dir or Path(run) / "sweep"
    check_out_path(out_path, force)
    if max_steps is not None and max_steps < 1:
        raise UserError("--max-steps must be >= 1")
    with progress_bar() as progress:
        s = run_sweep(
            run,
            targets,
            episodes,
            seed=seed,
            device=device,
            bf16="off" if no_bf16 else "auto",
            max_steps=max_steps,
            progress=progress,
        )
    write_sweep(s, out_path, force=force)
    from rich.table import Table

    table = Table(
        title=f"{s.protocol['model']} K={s.protocol['context']} on "
        f"{s.protocol['env_id']} {s.protocol['dataset_level']} "
        f"({episodes} episodes per target)"
    )
    for col in ("target", "norm.", "achieved", "95% CI", "normalized", "length"):
        table.add_column(col, justify="right")
    for r in s.table.itertuples():
        table.add_row(
            f"{r.target:.0f}",
            f"{r.target_normalized:.1f}",
            f"{r.return_mean:.1f} ± {r.return_std:.1f}",
            f"[{r.return_ci_low:.0f}, {r.return_ci_high:.0f}]",
            f"{r.normalized_mean:.1f}",
            f"{r.length_mean:.0f}",
        )
    out.print(table)
    err.print(f"wrote {out_path}/sweep.csv, sweep.json, sweep.md, episodes.csv")


@app.command()
def report(
    inputs: list[Path] = typer.Argument(
        ..., help="run directories, sweep directories, or folders holding them (a study)"
    ),
    out_dir: Path = typer.Option(Path("report"), "--out", "-o", help="report directory"),
    bootstrap: int = typer.Option(300, help="bootstrap resamples for each boundary's CI"),
    force: bool = typer.Option(False, "--force", help="replace an existing report directory"),
) -> None:
    """Boundaries, comparison tables and plots: report.md, report.html, tables/, figures/."""
    from dtbench.fsutil import check_out_path
    from dtbench.report import build, write_report

    check_out_path(out_dir, force)
    if bootstrap < 10:
        raise UserError("--bootstrap must be >= 10")
    r = build(list(inputs), n_boot=bootstrap)
    write_report(r, out_dir, force=force)
    for path, why in r.skipped:
        err.print(f"skipped {path}: {why}")
    err.print(f"wrote {out_dir}/report.md, report.html, tables/, figures/ ({len(r.curves)} curves)")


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


def _cell_logger():
    """A study's `live` callback for a non-terminal stderr: a timestamped line per cell
    that reaches done or failed."""
    from dtbench.provenance import utc_now

    seen: dict[str, str] | None = None

    def log(cells: dict[str, dict]) -> None:
        nonlocal seen
        if seen is None:  # the state the study starts from: cells not run now keep theirs
            seen = {name: c.get("status", "pending") for name, c in cells.items()}
        skipped = [
            name
            for name, c in cells.items()
            if c.get("status") == "done"
            and seen.get(name) != "done"
            and c.get("resumed") == "nothing to do"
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
    workers: int = typer.Option(
        None, help="cells at once (local executor) [default: cores / threads_per_cell]"
    ),
    status: bool = typer.Option(
        False, "--status", help="show the study directory's state and exit (runs nothing)"
    ),
) -> None:
    """Run a grid end to end: datasets, training, sweeps, report; resumable."""
    from rich.live import Live

    from dtbench.study.runner import run_study, select_cells, study_status, write_study_report
    from dtbench.study.spec import load_study, shipped_studies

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
    s = load_study(name)
    chosen = {c.name for c in select_cells(s, env)}
    target = out_dir or Path("studies") / s.name
    if status:
        st = study_status(target)
        # a file or pipe gets the table at its natural width, not cut to 80 columns
        (out if out.is_terminal else Console(width=240)).print(_cells_table(st["cells"]))
        counts = ", ".join(f"{v} {k}" for k, v in sorted(st["counts"].items()))
        lines = [f"{st['name']} in {target}: {counts}"]
        lines += [
            f"dataset {key}: {d['transitions']:,} transitions, collected in {d['collect_s']:.0f} s"
            for key, d in st["datasets"].items()
        ]
        lines.append(
            f"done cells: training {st['train_s'] / 3600:.2f} h, sweeps "
            f"{st['sweep_s'] / 60:.1f} min (summed over cells)"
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
                workers=workers,
            )
    else:  # a log file: one line per cell that finishes or fails, as it happens
        cells = run_study(
            s, target, executor, address, live=_cell_logger(), envs=env, workers=workers
        )
    rep = write_study_report(s, target)
    failed = [k for k, c in cells.items() if k in chosen and c.get("status") != "done"]
    if rep is not None:
        err.print(f"report: {rep / 'report.md'}")
    for k in failed:
        err.print(f"[red]failed[/] {k}: {cells[k].get('error')}")
    done = sum(c.get("status") == "done" for c in cells.values())
    n = len(chosen)
    err.print(f"{n - len(failed)}/{n} cells done ({done}/{len(cells)} in the study)")
    if failed:
        raise typer.Exit(1)


behavior_app = typer.Typer(
    no_args_is_help=True, rich_markup_mode=None, help="Train the behaviour policies (SAC)."
)
app.add_typer(behavior_app, name="behavior")


@behavior_app.command("train")
def behavior_train(
    envs: list[str] = typer.Argument(
        ...,
        metavar="ENV",
        help="hopper, halfcheetah, walker2d: one or more, trained together in one group",
    ),
    steps: int = typer.Option(None, help="total env steps [default: the recipe's 1,000,000]"),
    seed: int = typer.Option(0, help="learner seed"),
    work: Path = typer.Option(
        None, help="training directory, one env only [default: $DTBENCH_HOME/behavior/ENV-seedS]"
    ),
    learner: str = typer.Option(
        "dtbench", help="dtbench (batched lockstep SAC) or sb3 (Stable-Baselines3's SAC)"
    ),
    precision: str = typer.Option(
        "auto", help="dtbench learner: bf16 hidden layers, fp32, or auto (bf16 on AMX/CUDA)"
    ),
    threads: int = typer.Option(1, help="torch threads"),
) -> None:
    """Train (or resume training) SAC behaviour learners; checkpoints let them survive a stop."""
    from dataclasses import replace

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from dtbench.behavior.sac import SACRecipe
    from dtbench.envs import get_env

    infos = [get_env(e) for e in envs]
    if len({i.name for i in infos}) != len(infos):
        raise UserError("each env may appear once in a group")
    if steps is not None and steps < 1:
        raise UserError("--steps must be >= 1")
    if threads < 1:
        raise UserError("--threads must be >= 1")
    if learner not in ("dtbench", "sb3"):
        raise UserError(f"--learner must be dtbench or sb3, got {learner!r}")
    if precision not in ("auto", "bf16", "fp32"):
        raise UserError(f"--precision must be auto, bf16 or fp32, got {precision!r}")
    if work is not None and len(infos) > 1:
        raise UserError("--work names one learner's directory: give one env with it")
    if learner == "sb3" and len(infos) > 1:
        raise UserError("--learner sb3 trains one env at a time")
    works = (
        [work]
        if work
        else [data_home().parent / "behavior" / f"{i.name}-seed{seed}" for i in infos]
    )
    recipe = replace(
        SACRecipe(seed=seed, threads=threads), **({"total_steps": steps} if steps else {})
    )
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("eval return {task.fields[ret]:.0f}"),
        TextColumn("{task.fields[sps]:.0f} steps/s"),
        TimeElapsedColumn(),
        console=err,
    )
    with progress:
        if learner == "sb3":
            from dtbench.behavior.sac import train_behavior

            states = [train_behavior(infos[0], works[0], recipe, progress)]
        else:
            from dtbench.behavior.learner import train_group

            bf16 = None if precision == "auto" else precision == "bf16"
            states = train_group(infos, works, recipe, progress, bf16=bf16)
    for w, state in zip(works, states, strict=True):
        err.print(f"{w}: {state['steps_done']} steps, {state['wall_s'] / 60:.1f} min")


@behavior_app.command("select")
def behavior_select(
    env: str = typer.Argument(..., help="hopper, halfcheetah, walker2d"),
    work: Path = typer.Option(
        None, help="learner directory [default: $DTBENCH_HOME/behavior/ENV-seed0]"
    ),
    out_dir: Path = typer.Option(None, "--out", help="[default: datasets/policies/ENV]"),
    episodes: int = typer.Option(20, help="fresh episodes to measure each candidate"),
) -> None:
    """Pick the expert and medium snapshots of a learner and write them with their card."""
    from dtbench.behavior.levels import default_learner_dir
    from dtbench.behavior.shipped import select_policies
    from dtbench.envs import get_env

    info = get_env(env)
    card = select_policies(info, work or default_learner_dir(info), out_dir, episodes)
    for name in ("expert", "medium"):
        c = card[name]
        err.print(
            f"{name}: step {c['step']}, return {c['return_mean']:.0f} ± "
            f"{c['return_std']:.0f} ({c['normalized']:.1f} normalized)"
        )


bench_app = typer.Typer(
    no_args_is_help=True, rich_markup_mode=None, help="Measure throughput against baselines."
)
app.add_typer(bench_app, name="bench")


def _model_list(models: str) -> list[str]:
    from dtbench.models.config import MODEL_NAMES

    names = [m.strip() for m in models.split(",") if m.strip()]
    bad = [m for m in names if m not in MODEL_NAMES]
    if bad or not names:
        raise UserError(f"--models: unknown model(s) {', '.join(bad) or '(none)'}")
    return names


@bench_app.command("train")
def bench_train_cmd(
    steps: int = typer.Option(60, help="timed steps per model (after 10 warm-up steps)"),
    repeats: int = typer.Option(3, help="runs per model, interleaved; the median is reported"),
    models: str = typer.Option("dt,ddt", help="comma-separated models"),
    no_bf16: bool = typer.Option(False, "--no-bf16", help="fp32 instead of bf16 autocast"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object keyed by model"),
) -> None:
    """Training steps/s and tokens/s of the paper config (batch 64, K=20, 3×128)."""
    from dtbench.bench.train import bench_train

    names = _model_list(models)
    if steps < 1 or repeats < 1:
        raise UserError("--steps and --repeats must be >= 1")
    res = bench_train(tuple(names), steps=steps, bf16="off" if no_bf16 else "auto", repeats=repeats)
    if as_json:
        print(json.dumps(res, indent=2))
        return
    from rich.table import Table

    peak = res["_machine"]["matmul_peak_flops_per_s"]
    table = Table(
        title=f"bench train: paper config, batch 64, K=20 (median of {repeats} × "
        f"{steps} timed steps)"
    )
    for col in (
        "model",
        "tokens/step",
        "steps/s",
        "tokens/s",
        "matmul GFLOP/s",
        "of peak",
        "params",
        "bf16",
    ):
        table.add_column(col, justify="right")
    for name in names:
        r = res[name]
        table.add_row(
            name,
            str(r["seq_len"]),
            f"{r['steps_per_s']:.2f}",
            f"{r['tokens_per_s']:,.0f}",
            f"{r['matmul_flops_per_s'] / 1e9:.0f}",
            f"{100 * r['fraction_of_matmul_peak']:.1f}%",
            f"{r['parameters']:,}",
            str(r["bf16"]),
        )
    out.print(table)
    out.print(
        f"matmul peak measured here: {peak / 1e9:.0f} GFLOP/s "
        f"({res['_machine']['peak_dtype']}, {res['_machine']['threads']} threads)"
    )
    if "dt" in res and "ddt" in res:
        out.print(f"ddt / dt: {res['ddt']['steps_per_s'] / res['dt']['steps_per_s']:.2f}×")


@bench_app.command("eval")
def bench_eval_cmd(
    models: str = typer.Option("dt,ddt", help="comma-separated models"),
    env: str = typer.Option("hopper", help="env to roll out"),
    targets: int = typer.Option(10, help="targets in the sweep"),
    episodes: int = typer.Option(10, help="episodes per target"),
    serial_episodes: int = typer.Option(None, help="episodes the serial loop runs [default: all]"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object keyed by model"),
) -> None:
    """Env-steps/s of the batched sweep engine against a serial batch-1 loop."""
    from dtbench.bench.eval import bench_eval
    from dtbench.envs import get_env

    names = _model_list(models)
    if targets < 1 or episodes < 1:
        raise UserError("--targets and --episodes must be >= 1")
    res = bench_eval(tuple(names), get_env(env).name, targets, episodes, serial_episodes)
    if as_json:
        print(json.dumps(res, indent=2))
        return
    from rich.table import Table

    su = res["_setup"]
    table = Table(
        title=f"bench eval: {su['targets']} targets × {su['episodes']} episodes, "
        f"{su['env_id']}, paper-size models"
    )
    for col in (
        "model",
        "batched env-steps/s",
        "serial env-steps/s",
        "ratio",
        "mean ep. length",
        "batched precision",
    ):
        table.add_column(col, justify="right")
    for name in names:
        r = res[name]
        table.add_row(
            name,
            f"{r['batched_steps_per_s']:,.0f}",
            f"{r['serial_steps_per_s']:,.0f}",
            f"{r['ratio']:.1f}×",
            f"{r['mean_episode_length']:.0f}",
            r["batched_precision"],
        )
    out.print(table)


@bench_app.command("collect")
def bench_collect_cmd(
    env: str = typer.Option("hopper", help="env to roll out"),
    num_envs: int = typer.Option(8, "--num-envs", help="sub-envs of the vector env"),
    transitions: int = typer.Option(50_000, help="transitions per timed run"),
    repeats: int = typer.Option(3, help="interleaved runs; medians are reported"),
    learner_steps: int = typer.Option(
        2000, help="timed SAC updates per learner variant (0 skips the learner bench)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Collection steps/s (uniform and SAC-actor policies) against raw vector-env stepping, and
    the SAC learner's updates/s against Stable-Baselines3's."""
    from dtbench.bench.collect import bench_collect, bench_learner
    from dtbench.envs import get_env

    if num_envs < 1 or transitions < num_envs or repeats < 1 or learner_steps < 0:
        raise UserError(
            "--num-envs, --repeats >= 1, --transitions >= --num-envs, --learner-steps >= 0"
        )
    res = bench_collect(get_env(env).name, num_envs, transitions, repeats)
    if learner_steps:
        res["learner"] = bench_learner(get_env(env).name, learner_steps)
    if as_json:
        print(json.dumps(res, indent=2))
        return
    sps = res["steps_per_s"]
    out.print(
        f"{res['env_id']}, {num_envs} envs, {transitions:,} transitions, median of "
        f"{repeats}: raw stepping {sps['raw']:,.0f}/s; collect uniform "
        f"{sps['collect_random']:,.0f}/s ({res['ratio_random']:.2f}×); collect with a "
        f"2×256 SAC actor {sps['collect_sac_actor']:,.0f}/s ({res['ratio_sac_actor']:.2f}×)"
    )
    if learner_steps:
        lr = res["learner"]
        rates = ", ".join(
            f"{k} {v:,.0f}/s"
            + (f" ({lr['ratio_vs_sb3'][k]:.2f}×)" if k in lr["ratio_vs_sb3"] else "")
            for k, v in lr["updates_per_s"].items()
            if v is not None
        )
        out.print(f"SAC learner updates/s (one thread, per learner): {rates}")


def _sigterm(signum, frame):  # noqa: ARG001
    # SystemExit unwinds through the write-then-rename guards, so nothing half-written stays.
    sys.exit(128 + signum)


def main() -> None:
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        app()  # standalone: click prints usage errors itself and exits 2
    except UserError as e:
        err.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
        sys.exit(2)
