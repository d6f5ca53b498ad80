"""`dtbench bench train`: training throughput of the paper config on hopper-shaped data."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from dtbench.data.format import Trajectories
from dtbench.models import count_parameters
from dtbench.train.config import resolve_config
from dtbench.train.trainer import TrainingRun, new_run_meta


def hopper_shaped(n_episodes: int = 50, length: int = 1000, seed: int = 0) -> Trajectories:
    """Random arrays with Hopper-v5's dims and 1000-step episodes (content is irrelevant)."""
    rng = np.random.default_rng(seed)
    n = n_episodes * length
    timeouts = np.zeros(n, bool)
    timeouts[length - 1 :: length] = True
    return Trajectories(
        rng.normal(size=(n, 11)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, 3)).astype(np.float32),
        rng.uniform(0, 3, size=n).astype(np.float32),
        np.zeros(n, bool),
        timeouts,
        env_id="Hopper-v5",
        level="synthetic",
    )


def matmul_peak(dtype: torch.dtype, seconds: float = 1.0) -> float:
    """Measured matmul FLOP/s of this machine for `dtype` (2048² GEMMs)."""
    a = torch.randn(2048, 2048, dtype=dtype)
    b = torch.randn(2048, 2048, dtype=dtype)
    for _ in range(3):
        a @ b
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        n += 1
    return n * 2 * 2048**3 / (time.perf_counter() - t0)


def step_flops(cfg, batch_size: int) -> float:
    """Matmul FLOPs of one training step (forward + backward ≈ 3× forward), nanoGPT-style:
    6 · (transformer matmul params) · tokens + the attention score and value products."""
    m = cfg.model
    d, t, L = m.d_model, m.seq_len, m.n_layer
    per_layer = 12 * d * d * (1 if m.residual == "plain" else 2)  # gates add 12 d² more
    tokens = batch_size * t
    attn = 2 * 2 * batch_size * t * t * d * L  # QK^T and AV, forward
    return 3 * (2 * per_layer * L * tokens + attn)


def _time_one(
    name: str, data: Trajectories, tmp: Path, steps: int, warmup: int, bf16: str, overrides: dict
) -> tuple[float, TrainingRun]:
    cfg = resolve_config(
        "paper",
        name,
        11,
        3,
        {
            "bf16": bf16,
            "steps": warmup + steps,
            "log_every": 10**9,
            "checkpoint_every": 10**9,
            **overrides,
        },
    )
    run = Path(tempfile.mkdtemp(dir=tmp))
    ds = run / "data.bin"
    ds.write_bytes(b"synthetic")
    tr = TrainingRun(run, cfg, data, new_run_meta(cfg, ds, data, 0))
    marks: dict[int, float] = {}
    tr.train(on_step=lambda s: marks.__setitem__(s, time.perf_counter()))
    return steps / (marks[warmup + steps] - marks[warmup]), tr


def bench_train(
    models=("dt", "ddt"),
    steps: int = 60,
    warmup: int = 10,
    bf16: str = "auto",
    repeats: int = 3,
    overrides: dict | None = None,
    native_bf16: bool = False,
) -> dict:
    """Train each model `warmup + steps` steps, `repeats` times with the models interleaved
    (so a slow spell of a shared machine hits all of them); report medians of the timed steps.
    `native_bf16`: torch's own bf16 kernels where dtbench would emulate them."""
    from dtbench import device

    emulate, device.EMULATE_BF16 = device.EMULATE_BF16, not native_bf16
    try:
        return _bench_train(models, steps, warmup, bf16, repeats, overrides)
    finally:
        device.EMULATE_BF16 = emulate


def _bench_train(models, steps, warmup, bf16, repeats, overrides) -> dict:
    from dtbench.device import kernels_name

    data = hopper_shaped()
    times: dict[str, list[float]] = {m: [] for m in models}
    last: dict[str, TrainingRun] = {}
    with tempfile.TemporaryDirectory(prefix="dtbench-bench-") as tmp:
        for _ in range(repeats):
            for name in models:
                sps, last[name] = _time_one(
                    name, data, Path(tmp), steps, warmup, bf16, overrides or {}
                )
                times[name].append(sps)
    out: dict = {}
    for name in models:
        tr = last[name]
        sps = float(np.median(times[name]))
        out[name] = {
            "steps_per_s": sps,
            "steps_per_s_runs": times[name],
            "tokens_per_s": sps * tr.cfg.batch_size * tr.cfg.model.seq_len,
            "matmul_flops_per_s": step_flops(tr.cfg, tr.cfg.batch_size) * sps,
            "parameters": count_parameters(tr.model),
            "bf16": tr.bf16,
            "bf16_kernels": kernels_name(tr.device, tr.bf16),
            "seq_len": tr.cfg.model.seq_len,
            "device": str(tr.device),
        }
    # emulated bf16 matmuls run on fp32 kernels: their peak is fp32's
    native = [v["bf16"] and v["bf16_kernels"] != "emulated" for v in out.values()]
    dtype = torch.bfloat16 if any(native) else torch.float32
    peak = matmul_peak(dtype)
    for v in out.values():
        v["fraction_of_matmul_peak"] = v["matmul_flops_per_s"] / peak
    out["_machine"] = {
        "matmul_peak_flops_per_s": peak,
        "peak_dtype": str(dtype),
        "threads": torch.get_num_threads(),
        "repeats": repeats,
        "timed_steps": steps,
    }
    return out
