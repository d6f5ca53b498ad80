"""bf16 on a CPU without bf16 hardware: dtbench.device.bf16_kernels emulates bf16 matmuls
(fp32 kernels on bf16 operands, rounded to bf16), which must compute what bf16 computes."""

import contextlib

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from dtbench import device
from dtbench.device import _EmulatedBF16, bf16_kernels, emulates_bf16, kernels_name
from dtbench.models import build_model
from dtbench.train.config import resolve_config


def _grads(model, mode, bf16: bool) -> torch.Tensor:
    torch.manual_seed(0)
    b, t = 16, model.cfg.context
    s, a = torch.randn(b, t, 11), torch.rand(b, t, 3) * 2 - 1
    r, ts = torch.rand(b, t, 1), torch.arange(t).expand(b, t)
    model.zero_grad()
    with mode, torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        y = model(s, a, r, ts)
        (y.float() ** 2).mean().backward()
    return torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])


@pytest.mark.parametrize("name", ["dt", "ddt"])
def test_emulated_bf16_computes_what_bf16_computes(name):
    """The gradients of a training step under emulation lie far closer to torch's own bf16
    kernels' than fp32's do (measured 3e-4 against 3.5e-3 for DT): the emulation rounds where
    bf16 rounds. An emulation that left the matmuls in fp32 would sit at fp32's distance."""
    torch.manual_seed(0)
    model = build_model(resolve_config("smoke", name, 11, 3, {}).model).eval()
    native = _grads(model, contextlib.nullcontext(), True)
    emulated = _grads(model, _EmulatedBF16(), True)
    fp32 = _grads(model, contextlib.nullcontext(), False)

    def rel(x):
        return ((x - native).norm() / native.norm()).item()

    assert rel(fp32) > 1e-3  # bf16's rounding is visible at this size
    assert rel(emulated) < rel(fp32) / 2


# every aten matmul and attention op by name, independent of the emulation's own list
_MATMULS = {"linear", "matmul", "mm", "addmm", "bmm", "baddbmm", "addbmm", "mv", "addmv", "dot"}


class _Spy(TorchDispatchMode):
    """Records every matmul or attention op that reaches its kernel with a bf16 tensor."""

    def __init__(self):
        super().__init__()
        self.bf16_ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if (name in _MATMULS or "attention" in name) and any(
            isinstance(a, torch.Tensor) and a.dtype == torch.bfloat16 for a in args
        ):
            self.bf16_ops.append(str(func))
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("name", ["dt", "edt", "rvs"])
def test_no_bf16_matmul_reaches_a_kernel_under_emulation(name):
    """Every matmul and attention of a training step (forward and backward, dropout's math
    path and the flash path) and of a bf16-weights forward runs in fp32 under the emulation;
    without it the same step sends bf16 to them (so the spy can see them)."""
    model = build_model(resolve_config("smoke", name, 11, 3, {}).model)
    for train in (True, False):
        model.train(train)
        spy = _Spy()
        with spy:
            _grads(model, contextlib.nullcontext(), True)
        assert spy.bf16_ops  # the check can fail
        spy = _Spy()
        with spy, _EmulatedBF16():  # the emulation sits above the spy
            _grads(model, contextlib.nullcontext(), True)
        assert spy.bf16_ops == []
    half = build_model(resolve_config("smoke", name, 11, 3, {}).model).eval().to(torch.bfloat16)
    b, t = 4, half.cfg.context
    args = (torch.randn(b, t, 11), torch.rand(b, t, 3), torch.rand(b, t, 1))
    args = [x.to(torch.bfloat16) for x in args] + [torch.arange(t).expand(b, t)]
    spy = _Spy()
    with torch.inference_mode(), spy:
        half.predict_last(*args)
    assert spy.bf16_ops  # evaluation's ops reach the mode whole (aten.linear): seen
    spy = _Spy()
    with torch.inference_mode(), spy, _EmulatedBF16():
        out = half.predict_last(*args)
    assert spy.bf16_ops == [] and out.dtype == torch.bfloat16


def test_emulation_only_where_bf16_lacks_hardware(monkeypatch):
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(device, "cpu_has_fast_bf16", lambda: False)
    assert emulates_bf16(cpu, True) and kernels_name(cpu, True) == "emulated"
    assert isinstance(bf16_kernels(cpu, True), _EmulatedBF16)
    assert not emulates_bf16(cpu, False) and kernels_name(cpu, False) is None
    assert not emulates_bf16(cuda, True) and kernels_name(cuda, True) == "native"
    monkeypatch.setattr(device, "cpu_has_fast_bf16", lambda: True)
    assert not emulates_bf16(cpu, True) and kernels_name(cpu, True) == "native"
    assert isinstance(bf16_kernels(cpu, True), contextlib.nullcontext)
