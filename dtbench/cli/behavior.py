"""Behaviour policies: `dtbench behavior train` and `select`."""

from __future__ import annotations

from pathlib import Path

import typer

from dtbench.cli.common import app, check_seed, err, progress_bar, sub_app
from dtbench.errors import UserError

behavior_app = sub_app("Train the behaviour policies (SAC).")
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
    eval_every: int = typer.Option(
        None,
        help="env steps between evaluations and actor snapshots (what select picks from) "
        "[default: the recipe's 10,000; a resumed learner keeps its own unless given]",
    ),
    work: Path = typer.Option(
        None, help="training directory, one env only [default: $DTBENCH_HOME/behavior/ENV-seedS]"
    ),
    learner: str = typer.Option(
        "dtbench", help="dtbench (batched lockstep SAC) or sb3 (Stable-Baselines3's SAC)"
    ),
    precision: str = typer.Option(
        "auto",
        help="dtbench learner: bf16 hidden layers, fp32, or auto (bf16 on CUDA, AMX, AVX-512 BF16)",
    ),
    threads: int = typer.Option(1, help="torch threads"),
) -> None:
    """Train (or resume training) SAC behaviour learners; checkpoints let them survive a stop."""
    from dataclasses import replace

    from dtbench.behavior.recipe import SACRecipe
    from dtbench.envs import get_env
    from dtbench.paths import behavior_dir

    check_seed(seed)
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
    works = [work] if work else [behavior_dir(i.name, seed) for i in infos]
    if eval_every is not None and eval_every < 1:
        raise UserError("--eval-every must be >= 1")
    recipe = replace(
        SACRecipe(seed=seed, threads=threads, eval_every=eval_every or 10_000),
        **({"total_steps": steps} if steps else {}),
    )
    progress = progress_bar("eval return {task.fields[ret]:.0f}", "{task.fields[sps]:.0f} steps/s")
    with progress:
        if learner == "sb3":
            from dtbench.behavior.sb3 import train_behavior

            states = [train_behavior(infos[0], works[0], recipe, progress)]
        else:
            from dtbench.behavior.train import train_group

            bf16 = None if precision == "auto" else precision == "bf16"
            states = train_group(infos, works, recipe, progress, bf16=bf16, eval_every=eval_every)
    for w, state in zip(works, states, strict=True):
        err.print(f"{w}: {state['steps_done']} steps, {state['wall_s'] / 60:.1f} min")


@behavior_app.command("select")
def behavior_select(
    env: str = typer.Argument(..., help="hopper, halfcheetah, walker2d"),
    work: Path = typer.Option(
        None, help="learner directory [default: $DTBENCH_HOME/behavior/ENV-seed0]"
    ),
    out_dir: Path = typer.Option(None, "--out", help="[default: datasets/policies/RULE/ENV]"),
    rule: str = typer.Option(
        "d4rl-match",
        help="d4rl-match (medium within ±10% of D4RL's medium return, expert at D4RL's level) "
        "or v1 (medium at 1/3–1/2 of the expert)",
    ),
    episodes: int = typer.Option(20, help="fresh episodes to measure each candidate"),
    medium_only: bool = typer.Option(
        False,
        "--medium-only",
        help="d4rl-match: ship the medium and its replay before the learner reaches the "
        "expert floor (a later full select into the same folder keeps them)",
    ),
    conservative: bool = typer.Option(
        True,
        help="also pick the NeoRL-style conservative-low/medium/high policies (deterministic "
        "returns at 25/50/75% of the expert's)",
    ),
) -> None:
    """Pick the expert and medium snapshots of a learner and write them with their card."""
    from dtbench.behavior.levels import default_learner_dir
    from dtbench.behavior.shipped import select_policies
    from dtbench.envs import get_env

    info = get_env(env)
    with err.status("measuring snapshots") as status:
        card = select_policies(
            info,
            work or default_learner_dir(info),
            out_dir,
            episodes,
            rule,
            conservative and not medium_only,
            medium_only,
            progress=status.update,
        )
    for name in (
        "expert",
        "medium",
        "conservative-low",
        "conservative-medium",
        "conservative-high",
    ):
        if card.get(name) is None:
            continue
        c = card[name]
        err.print(
            f"{name}: step {c['step']}, return {c['return_mean']:.0f} ± "
            f"{c['return_std']:.0f} ({c['normalized']:.1f} normalized)"
        )


@behavior_app.command("pack")
def behavior_pack(
    envs: list[str] = typer.Argument(..., metavar="ENV", help="the learners to pack"),
    seed: int = typer.Option(0, help="learner seed"),
    out_dir: Path = typer.Option(
        Path("learners"), "--out", help="folder that receives ENV-seedS/ for each learner"
    ),
    snapshots: int = typer.Option(5, help="keep the snapshots of this many best evaluations"),
) -> None:
    """Write a learner's state small enough to commit (its replay as actions only), so that
    a fresh clone can `unpack` it and resume training."""
    from dtbench.behavior.portable import pack
    from dtbench.envs import get_env
    from dtbench.paths import behavior_dir

    check_seed(seed)
    for e in envs:
        info = get_env(e)
        dest = out_dir / f"{info.name}-seed{seed}"
        meta = pack(behavior_dir(info.name, seed), dest, snapshots)
        size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file())
        err.print(f"{dest}: {meta['steps_done']:,} steps, {size / 1e6:.1f} MB")


@behavior_app.command("unpack")
def behavior_unpack(
    packed: list[Path] = typer.Argument(..., metavar="DIR", help="folders `pack` wrote"),
) -> None:
    """Rebuild learners from their packed state into $DTBENCH_HOME/behavior/ (the replay is
    re-simulated from the actions and checked against its recorded hashes)."""
    from dtbench.behavior.portable import PACKED, unpack
    from dtbench.envs import get_env
    from dtbench.fsutil import read_json
    from dtbench.paths import behavior_dir

    for p in packed:
        if not (p / PACKED).is_file():
            raise UserError(f"{p} is not a packed learner (no {PACKED})")
        meta = read_json(p / PACKED)
        work = behavior_dir(get_env(meta["env_id"]).name, meta["seed"])
        unpack(p, work)
        err.print(f"{work}: {meta['steps_done']:,} steps rebuilt and checked")
