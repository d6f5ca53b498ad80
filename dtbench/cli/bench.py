"""Benchmarks: `dtbench bench train|eval|collect`."""

from __future__ import annotations

import json

import typer

from dtbench.cli.common import app, out, sub_app, table
from dtbench.errors import UserError

bench_app = sub_app("Measure throughput against baselines.")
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
    no_bf16: bool = typer.Option(False, "--no-bf16", help="fp32 (the same as --bf16 off)"),
    bf16: str = typer.Option(
        "auto",
        "--bf16",
        help="auto (bf16 autocast with bf16 hardware or CUDA), on (bf16 autocast; emulated "
        "matmuls on a CPU without bf16 hardware) or off",
    ),
    native_bf16: bool = typer.Option(
        False, "--native-bf16", help="with bf16 on: torch's own bf16 kernels, never emulated"
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object keyed by model"),
) -> None:
    """Training steps/s and tokens/s of the paper config (batch 64, K=20, 3×128)."""
    from dtbench.bench.train import bench_train

    names = _model_list(models)
    if steps < 1 or repeats < 1:
        raise UserError("--steps and --repeats must be >= 1")
    if bf16 not in ("auto", "on", "off"):
        raise UserError(f"--bf16 must be auto, on or off, got {bf16!r}")
    res = bench_train(
        tuple(names),
        steps=steps,
        bf16="off" if no_bf16 else bf16,
        repeats=repeats,
        native_bf16=native_bf16,
    )
    if as_json:
        print(json.dumps(res, indent=2))
        return
    peak = res["_machine"]["matmul_peak_flops_per_s"]
    title = f"bench train: paper config, batch 64, K=20 (median of {repeats} × {steps} timed steps)"
    cols = ["model", "tokens/step", "steps/s", "tokens/s", "matmul GFLOP/s", "of peak", "params"]
    rows = [
        [
            name,
            str(r["seq_len"]),
            f"{r['steps_per_s']:.2f}",
            f"{r['tokens_per_s']:,.0f}",
            f"{r['matmul_flops_per_s'] / 1e9:.0f}",
            f"{100 * r['fraction_of_matmul_peak']:.1f}%",
            f"{r['parameters']:,}",
            str(r["bf16"]) + (" (emulated)" if r["bf16_kernels"] == "emulated" else ""),
        ]
        for name, r in ((n, res[n]) for n in names)
    ]
    out.print(table(title, [*cols, "bf16"], rows))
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
    su = res["_setup"]
    title = (
        f"bench eval: {su['targets']} targets × {su['episodes']} episodes, "
        f"{su['env_id']}, paper-size models"
    )
    cols = ["model", "batched env-steps/s", "serial env-steps/s", "ratio", "mean ep. length"]
    rows = [
        [
            name,
            f"{r['batched_steps_per_s']:,.0f}",
            f"{r['serial_steps_per_s']:,.0f}",
            f"{r['ratio']:.1f}×",
            f"{r['mean_episode_length']:.0f}",
            r["batched_precision"],
        ]
        for name, r in ((n, res[n]) for n in names)
    ]
    out.print(table(title, [*cols, "batched precision"], rows))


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
    if 0 < learner_steps < 100:
        raise UserError(
            f"--learner-steps {learner_steps}: give 0 or at least 100 (fewer updates are too "
            "few to time)"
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
