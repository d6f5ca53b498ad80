"""Device and precision choice, shared by training, evaluation, the behaviour learner and
the benchmarks."""

from __future__ import annotations

import functools
from contextlib import nullcontext
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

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


# False: bf16 on torch's own kernels everywhere (`dtbench bench train --native-bf16`, which
# measures what the emulation saves)
EMULATE_BF16 = True


def emulates_bf16(device: torch.device, bf16: bool) -> bool:
    """Whether bf16 runs here on `bf16_kernels`' emulated matmuls: bf16 on a CPU without bf16
    in hardware (AVX2, AVX-512 without BF16)."""
    return EMULATE_BF16 and bf16 and device.type == "cpu" and not cpu_has_fast_bf16()


def kernels_name(device: torch.device, bf16: bool) -> str | None:
    """run.json's and sweep.json's `bf16_kernels`: "emulated" or "native" (None in fp32)."""
    return None if not bf16 else ("emulated" if emulates_bf16(device, bf16) else "native")


def bf16_kernels(device: torch.device, bf16: bool):
    """The context a bf16 forward and backward run in. On a CPU without bf16 in hardware,
    torch's own bf16 matmuls are a slow fallback (a paper-size DT step 14× fp32, RvS 32×,
    measured on an AVX2 EPYC: docs/benchmarks.md, "bf16 without bf16 hardware"); there this
    computes each bf16 matmul, and attention, as its fp32 kernel on the same bf16 operands,
    rounded back to bf16. That is the arithmetic of AMX and AVX-512 BF16 (bf16 operands,
    whose products are exact in fp32, summed in fp32, a bf16 result), at 1.1–1.25× fp32's
    time; what differs is the order of the fp32 sums, as between any two kernels, and inside
    attention its intermediates (the softmax), kept in fp32. Everywhere else (fp32, CUDA,
    bf16 hardware) it does nothing."""
    return _EmulatedBF16() if emulates_bf16(device, bf16) else nullcontext()


class _EmulatedBF16(TorchDispatchMode):
    """A dispatch mode (below autocast and autograd, so the backward's matmuls too) that
    runs the aten matmul and CPU attention ops given bf16 tensors in fp32 and rounds their
    results to bf16. Every other op runs as it is."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in _OUT_BF16 and any(_is_bf16(a) for a in args):
            out = func(*[_up(a) for a in args], **{k: _up(v) for k, v in kwargs.items()})
            if isinstance(out, torch.Tensor):
                return out.to(torch.bfloat16)
            keep = _OUT_BF16[func]  # which outputs were bf16 (the attention's logsumexp is fp32)
            return tuple(o.to(torch.bfloat16) if i in keep else o for i, o in enumerate(out))
        return func(*args, **kwargs)


def _is_bf16(a) -> bool:
    return isinstance(a, torch.Tensor) and a.dtype == torch.bfloat16


def _up(a):
    return a.float() if _is_bf16(a) else a


_aten = torch.ops.aten
# op -> the indices of its outputs that are bf16 when its inputs are (all, for one tensor)
_OUT_BF16 = {
    **{
        op: (0,)
        for op in (
            # under inference_mode (evaluation) composite ops reach the mode whole, not
            # decomposed into the kernels below
            _aten.linear.default,
            _aten.matmul.default,
            _aten.mm.default,
            _aten.addmm.default,
            _aten.bmm.default,
            _aten.baddbmm.default,
            _aten.addbmm.default,
            _aten.mv.default,
            _aten.addmv.default,
            _aten.dot.default,
        )
    },
    _aten.scaled_dot_product_attention.default: (0,),  # whole, as aten.linear
    _aten._scaled_dot_product_flash_attention_for_cpu.default: (0,),  # (out, logsumexp)
    _aten._scaled_dot_product_flash_attention_for_cpu_backward.default: (0, 1, 2),
}
