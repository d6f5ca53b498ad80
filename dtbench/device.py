"""Device and precision choice, shared by training, evaluation, the behaviour learner and
the benchmarks."""

from __future__ import annotations

import functools
from contextlib import nullcontext
from pathlib import Path

import torch

from dtbench.errors import UserError

DEVICES = ("auto", "cpu", "cuda")


def check_device_name(name: str, flag: str = "--device") -> str:
    if name not in DEVICES:
        raise UserError(f"{flag} must be auto, cpu or cuda, got {name!r}")
    return name


def pick_device(name: str) -> torch.device:
    """auto: CUDA when available, else the CPU; cuda without a CUDA device is an error."""
    check_device_name(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for but no CUDA device is available")
    return torch.device(name)


@functools.cache
def cpu_info() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo ("model name", "flags", …); {} where
    there is none."""
    info: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return info
    for ln in text.splitlines():
        key, _, value = ln.partition(":")
        info.setdefault(key.strip(), value.strip())
    return info


def _cpu_flags() -> set[str]:
    return set(cpu_info().get("flags", "").split())


@functools.cache
def cpu_has_amx() -> bool:
    """AMX bf16 tiles (Linux: the `amx_bf16` CPU flag), where bf16 matmuls are ~8× fp32."""
    return "amx_bf16" in _cpu_flags()


@functools.cache
def cpu_has_fast_bf16() -> bool:
    """bf16 matmuls in hardware: AMX tiles, or AVX-512 BF16 dot products (`avx512_bf16`,
    e.g. AMD Zen 4). On an AVX-512 BF16 EPYC without AMX, bf16 autocast trained paper-size
    DT, DDT and BC 1.6–1.7× as fast as fp32 at one thread (RvS 2.2×) and swept 1.7–1.8× as
    fast; without either, bf16 is emulated and slower than fp32 (docs/benchmarks.md)."""
    return bool({"amx_bf16", "avx512_bf16"} & _cpu_flags())


def use_bf16(setting: str, device: torch.device) -> bool:
    """auto: on CUDA with bf16 support, and on CPUs with bf16 in hardware (AMX tiles or
    AVX-512 BF16)."""
    if setting != "auto":
        return setting == "on"
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return cpu_has_fast_bf16()


def precision_name(bf16: bool) -> str:
    """How a run trains: its run.json `precision` (a study keeps one for all its cells)."""
    return "bf16 autocast" if bf16 else "fp32"


def autocast(device: torch.device, enabled: bool):
    return torch.autocast(device.type, dtype=torch.bfloat16) if enabled else nullcontext()
