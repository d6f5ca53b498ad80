"""One study, one dataset per level and one precision per env and setting.

A study is resumed over many sessions, and the machine under it may change between them.
Two things that make its cells comparable do not survive every such change:

- the data: a fresh machine collects each level again (a published study keeps no
  datasets), and a collection is bit-exact only on the same BLAS kernels: the behaviour
  policies' matmuls round differently on OpenBLAS's kernels for AVX2 and for AVX-512, a
  last-bit difference in one action and the simulator gives another trajectory. The study
  collects a refused dataset again on each other set of kernels the processor runs
  (dtbench.behavior.kernels), so that an AVX-512 machine OpenBLAS does not know collects
  the data of one it does;
- the precision: bf16 = "auto" trains in bf16 autocast on CUDA and on CPUs with AMX or
  AVX-512 BF16, in fp32 on every other machine.

A cell trained on other data or at another precision than the cells done before it would
pool with them in the report as one configuration's seeds. These checks refuse it, before
any work, with the cells it disagrees with.

The unit is the env: every comparison a report makes is paired within one dataset and every
per-env claim (a mean over levels) within one env, so the cells of one env share one
precision, while two envs may have been made on two kinds of machine (one kind each; their
data bind them to it anyway). An aggregate across envs then pools envs of two precisions;
the report's protocol lists them.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from dtbench.errors import UserError
from dtbench.study.cells import Job
from dtbench.study.spec import name_parts

SWEEP_PRECISION = {"bf16 weights": "bf16 autocast", "fp32": "fp32"}


def _meta(job: Job) -> dict | None:
    try:
        return json.loads((Path(job.run) / "run.json").read_text())
    except (OSError, ValueError):
        return None


def run_precisions(run: str | Path, meta: dict) -> list[str]:
    """What a cell's run trained in; for a run made before run.json recorded it, what its
    sweeps ran in (a study sweeps each cell where it trained it, at the same setting)."""
    from dtbench.train.rundir import precisions

    got = precisions(meta)
    if got:
        return got
    for p in sorted(Path(run).glob("sweep*/sweep.json")):
        try:
            prec = json.loads(p.read_text())["protocol"]["precision"]
        except (OSError, ValueError, KeyError):
            continue
        return [SWEEP_PRECISION.get(prec, prec)]
    return []


def precision_here(job: Job) -> str:
    from dtbench.device import pick_device, precision_name, use_bf16

    return precision_name(use_bf16(job.bf16_setting, pick_device(job.config["device"])))


EMULATED = " (emulated bf16 matmuls)"


def mode_of(run: str | Path, meta: dict) -> str:
    """What a run trained in, as `--status` counts it: its first precision, "bf16 autocast
    (emulated bf16 matmuls)" where any of its steps ran on emulated matmuls
    (dtbench.device.bf16_kernels); "" where nothing says."""
    from dtbench.train.rundir import bf16_kernels_of

    prec = next(iter(run_precisions(run, meta)), "")
    emulated = prec == "bf16 autocast" and "emulated" in bf16_kernels_of(meta)
    return prec + (EMULATED if emulated else "")


def mode_here(job: Job) -> str:
    """What `job` would train in here, as `mode_of` names a run's."""
    from dtbench.device import emulates_bf16, pick_device

    prec = precision_here(job)
    bf16 = prec == "bf16 autocast"
    return prec + (EMULATED if emulates_bf16(pick_device(job.config["device"]), bf16) else "")


def precision_refusals(cells: list[Job], todo: list[Job]) -> dict[str, str]:
    """Every cell of one env and bf16 setting trains in one precision: per env, the one-line
    refusal of the cells left to train or sweep here (`todo`) that would not train in what
    that env's cells with a run (any of `cells`) trained in; {} where all match."""
    made: dict[tuple, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for job in cells:
        meta = _meta(job)
        for prec in run_precisions(job.run, meta) if meta else []:
            made[job.env, job.config["bf16"]][prec].append(job.cell)
    refused: dict[str, str] = {}
    for job in todo:
        here, before = precision_here(job), made.get((job.env, job.config["bf16"]), {})
        other = {p: c for p, c in before.items() if p != here}
        if other and job.env not in refused:
            from dtbench.provenance import machine

            prec, names = next(iter(other.items()))
            refused[job.env] = (
                f"{len(set(names))} {job.env} cells of this study trained in {prec} (e.g. "
                f"{names[0]}); on this machine ({machine()['cpu']}) {job.cell} would train in "
                f'{here} (bf16 = "{job.bf16_setting}")'
            )
    return refused


def check_precision(cells: list[Job], todo: list[Job]) -> None:
    """`precision_refusals` as an error: the first refusal, with the envs that may go on here."""
    refused = precision_refusals(cells, todo)
    if refused:
        env, why = next(iter(refused.items()))
        fine = list(dict.fromkeys(j.env for j in todo if j.env not in refused))
        raise UserError(
            f"{why}: finish {env} on the kind of machine that made its cells"
            + (f" (here: --env {' --env '.join(fine)})" if fine else "")
            + ", or start a new study directory (--skip-refused runs what this machine can)"
        )


def data_refusal(cells: list[Job], key: str, path: Path) -> tuple[str, str] | None:
    """Every cell of one level trains on one dataset: None where the dataset the study has
    just found or collected for `key` is the one the cells with a run trained on (or no cell
    has a run yet); else (a one-line refusal, the dataset's content fingerprint)."""
    from dtbench.data.format import load
    from dtbench.train.rundir import content_fingerprint, same_dataset

    made = trained_on(cells, key)
    if not made:
        return None
    data = load(path)
    here = content_fingerprint(data)
    other = {fp: c for fp, c in made.items() if not same_dataset(fp, path, data)}
    if not other:
        return None
    fp, names = next(iter(other.items()))
    why = (
        f"{path} ({here[:20]}…) is not the {key} data {len(set(names))} cells of this "
        f"study trained on ({fp[:20]}…, e.g. {names[0]}): a collection is bit-exact "
        "only on the same BLAS kernels"
    )
    return why, here


def trained_on(cells: list[Job], key: str) -> dict[str, list[str]]:
    """The datasets the cells of `key` with a run trained on: fingerprint -> cell names."""
    made: dict[str, list[str]] = defaultdict(list)
    for job in cells:
        meta = _meta(job)
        if meta and Path(job.dataset).stem == key:
            made[meta["dataset"]["fingerprint"]].append(job.cell)
    return made


def data_error(why: str) -> UserError:
    """A `data_refusal` as the error a study stops with."""
    return UserError(
        f"{why}; finish the study on a machine that runs the kernels that made its cells "
        "(here, only the levels whose data match: --dataset ENV-LEVEL, or --skip-refused), "
        "or start a new study directory"
    )


def machine_kind() -> str:
    """This machine as `cpu_label` names a run's: the kind a refusal is recorded under."""
    from dtbench.provenance import machine

    return cpu_label({"machine": machine()})


def cpu_label(meta: dict, missing: str = "not recorded") -> str:
    """The CPU a run's run.json records, as "MODEL NAME (family F model M, ISA)": one model
    name covers several kinds of processor."""
    m = meta.get("machine") or {}
    kind = ", ".join(m[k] for k in ("cpu_id", "isa") if m.get(k))
    return (m.get("cpu") or missing) + (f" ({kind})" if kind else "")


def made_on(out: Path, cells: dict[str, dict]) -> dict[str, dict[str, Any]]:
    """Per env, what its cells with a run trained in and on which CPUs: {env: {"precision":
    {name: cells}, "cpu": {model: cells}}} (a run made before run.json recorded its machine
    counts under "not recorded"; a bf16 run with any of its steps on emulated matmuls,
    dtbench.device.bf16_kernels, under "bf16 autocast (emulated bf16 matmuls)")."""
    got: dict[str, dict[str, Any]] = {}
    for name in cells:
        run = out / "runs" / name
        try:
            meta = json.loads((run / "run.json").read_text())
        except (OSError, ValueError):
            continue
        env = got.setdefault(name_parts(name)[0], {"precision": {}, "cpu": {}})
        from dtbench.train.rundir import bf16_kernels_of

        emulated = EMULATED if "emulated" in bf16_kernels_of(meta) else ""
        for prec in dict.fromkeys(run_precisions(run, meta)):
            prec += emulated if prec == "bf16 autocast" else ""
            env["precision"][prec] = env["precision"].get(prec, 0) + 1
        cpu = cpu_label(meta)
        env["cpu"][cpu] = env["cpu"].get(cpu, 0) + 1
    return got
