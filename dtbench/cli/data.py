"""Datasets: collect, inspect, import, export."""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer

from dtbench.cli.common import app, check_seed, err, out, progress_bar
from dtbench.errors import UserError


@app.command()
def collect(
    env: str = typer.Argument(..., help="hopper, halfcheetah, walker2d (or a Gymnasium id)"),
    level: str = typer.Argument(
        ...,
        help="random, medium, medium-replay, medium-expert, expert, or NeoRL-style "
        "conservative-low, conservative-medium, conservative-high",
    ),
    transitions: int = typer.Option(
        None,
        "--transitions",
        "-n",
        help="transitions to keep [default: 1M; medium-expert 2M; medium-replay all]",
    ),
    trajectories: int = typer.Option(
        None,
        help="budget in whole episodes instead (NeoRL's 100, 1,000, 10,000) [default for "
        "the conservative levels: 1,000]",
    ),
    seed: int = typer.Option(0, help="seed of resets and actions; the same seed, the same data"),
    out_path: Path = typer.Option(
        None, "--out", "-o", help="output file [default: $DTBENCH_HOME/datasets/ENV-LEVEL-v5.hdf5]"
    ),
    num_envs: int = typer.Option(8, "--num-envs", help="parallel sub-envs in the vector env"),
    learner: Path = typer.Option(
        None,
        help="medium-replay: read this learner directory's replay buffer "
        "[default: the shipped datasets/policies/SET/ENV/replay.hdf5]",
    ),
    retrain: bool = typer.Option(
        False,
        "--retrain",
        help="retrain the behaviour policies from "
        "scratch with the recipe (hours) instead of the shipped ones",
    ),
    policies: str = typer.Option(
        "d4rl-match",
        help="behaviour policy set: d4rl-match (medium at D4RL's medium return) or v1 "
        "(the first set, seed-study-cpu's)",
    ),
    medium: Path = typer.Option(
        None,
        help="medium-expert: take this medium dataset as the first half when it was "
        "collected with the same seed, N/2 transitions, sub-envs and policies (else the half "
        "is rolled out) [default: $DTBENCH_HOME/datasets/ENV-medium-v5.hdf5 if there]",
    ),
    force: bool = typer.Option(False, "--force", help="replace an existing output file"),
) -> None:
    """Build a D4RL-style dataset by rolling out a behaviour policy."""
    from dtbench.behavior.kernels import KERNEL_FREE, pinned_core
    from dtbench.behavior.levels import build_dataset
    from dtbench.behavior.sets import check_set
    from dtbench.data.format import save
    from dtbench.envs import check_level, get_env
    from dtbench.fsutil import check_out_path
    from dtbench.paths import default_dataset_path

    info = get_env(env)
    check_level(level)
    check_seed(seed)
    check_set(policies)
    if transitions is not None and transitions <= 0:
        raise UserError(f"--transitions must be positive, got {transitions}")
    if num_envs <= 0:
        raise UserError(f"--num-envs must be positive, got {num_envs}")
    path = out_path or default_dataset_path(info.name, level)
    check_out_path(path, force)
    if medium is not None and level != "medium-expert":
        raise UserError("--medium is for medium-expert only")
    if level not in KERNEL_FREE:
        pinned_core()  # a pin OpenBLAS did not take: refused before anything is collected
    medium, first_half = _medium_half(info, medium) if level == "medium-expert" else (None, None)
    if retrain and level != "random":
        learner = _retrain(info, seed, policies)
        first_half = None  # made by the shipped policies, not the retrained ones
    with progress_bar() as progress:
        t = build_dataset(
            info,
            level,
            transitions,
            seed=seed,
            num_envs=num_envs,
            progress=progress,
            learner_dir=learner,
            policy_set=policies,
            trajectories=trajectories,
            medium=first_half,
        )
    save(t, path)
    core = t.attrs.get("blas_core")
    err.print(
        f"wrote {path}: {t.num_transitions} transitions, {t.num_episodes} episodes, "
        f"mean return {t.episode_returns.mean():.1f}"
        + (f", on OpenBLAS {core} kernels" if core else "")
    )
    if first_half is not None:
        taken = t.attrs.get("medium_half_from") is not None
        err.print(
            f"medium half: {'taken from' if taken else 'rolled out; not the same collection as'}"
            f" {medium}"
        )


def _medium_half(info, path: Path | None):
    """(path, dataset) of the medium dataset medium-expert may take its first half from:
    `path`, which must be a readable dataset, else the default medium file where there is a
    readable one; (None, None) when there is none."""
    from dtbench.data.format import load
    from dtbench.paths import default_dataset_path

    if path is not None:
        if not path.is_file():
            raise UserError(f"--medium {path}: no such file")
        return path, load(path)
    path = default_dataset_path(info.name, "medium")
    try:
        return (path, load(path)) if path.is_file() else (None, None)
    except UserError:  # not asked for: an unreadable file there is simply not used
        return None, None


def _retrain(info, seed: int, rule: str) -> Path:
    """Run the behaviour recipe from scratch into $DTBENCH_HOME, select its policies there and
    point this process at them. Resumable: a second run continues the same training."""
    from dtbench.behavior.recipe import SACRecipe
    from dtbench.behavior.shipped import select_policies
    from dtbench.behavior.train import train_group
    from dtbench.paths import behavior_dir, retrained_policies

    work = behavior_dir(info.name, seed, "-retrain")
    with progress_bar() as progress:
        train_group([info], [work], SACRecipe(seed=seed), progress)
    select_policies(info, work, retrained_policies() / info.name, rule=rule)
    os.environ["DTBENCH_POLICIES"] = str(retrained_policies())
    return work


@app.command()
def inspect(
    path: Path = typer.Argument(..., help="a dtbench dataset (.hdf5)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Show what a dataset holds: env, level, episodes, returns, normalized scores, provenance."""
    from rich.table import Table

    from dtbench.data.format import load, summary

    s = summary(load(path))
    if as_json:
        print(json.dumps(s, indent=2))
        return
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
    t = Table(title=str(path), show_header=False)
    t.add_column(style="bold")
    t.add_column()
    for k, v in rows:
        t.add_row(k, v)
    out.print(t)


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
    from dtbench.paths import default_dataset_path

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
