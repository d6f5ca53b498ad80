"""`dtbench check-model`: the interface checks a model must pass to be benchmarked.

On a tiny synthetic batch (hopper's dims, K = 4, right-padded segments): it builds, forward
gives (B, K, act_dim), a position never sees later positions (so padding cannot leak into
real predictions), a model that says `reads_history = False` acts at the last position on
that step alone, `predict_last` on a history of n ≤ K steps equals the full forward's
position n − 1, evaluation is deterministic, one training step gives a finite loss and
finite gradients, and the weights survive a safetensors round trip. No NaN anywhere.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import torch

from dtbench.models import build_model
from dtbench.models.config import ModelConfig

B, K, OBS, ACT = 3, 4, 11, 3


def _inputs(g: torch.Generator):
    s = torch.randn(B, K, OBS, generator=g)
    a = torch.rand(B, K, ACT, generator=g) * 2 - 1
    r = torch.rand(B, K, 1, generator=g) * 3
    t = torch.arange(K).repeat(B, 1)
    return s, a, r, t


def run_checks(name: str, options: dict | None = None) -> list[tuple[str, bool, str]]:
    """(check, passed, detail) for each check, in order; stops at the first failure."""
    results: list[tuple[str, bool, str]] = []
    cfg = ModelConfig(
        model=name,
        obs_dim=OBS,
        act_dim=ACT,
        context=K,
        n_layer=1,
        d_model=32,
        options=options or {},
    )
    g = torch.Generator().manual_seed(0)
    inputs = _inputs(g)
    state: dict = {}

    def check(label: str, fn: Callable[[], str | None]) -> bool:
        try:
            problem = fn()
        except Exception as e:  # a plugin's error is the check's result
            problem = f"{type(e).__name__}: {e}"
        results.append((label, problem is None, problem or "ok"))
        return problem is None

    def build():
        torch.manual_seed(0)
        state["model"] = build_model(cfg).eval()
        if not isinstance(getattr(state["model"], "uses_rtg", None), bool):
            return "the model has no boolean `uses_rtg`"
        if not isinstance(getattr(state["model"], "reads_history", True), bool):
            return "the model's `reads_history` is not a boolean"
        return None

    def shapes():
        with torch.no_grad():
            out = state["model"](*inputs)
        if tuple(out.shape) != (B, K, ACT):
            return f"forward gave {tuple(out.shape)}, expected {(B, K, ACT)}"
        if not torch.isfinite(out).all():
            return "forward gave NaN or inf"
        state["out"] = out
        return None

    def causal():
        s, a, r, t = (x.clone() for x in inputs)
        s[:, 2:] += 5.0
        a[:, 2:] = -a[:, 2:]
        r[:, 2:] += 2.0
        with torch.no_grad():
            out = state["model"](s, a, r, t)
        if not torch.allclose(out[:, :2], state["out"][:, :2], atol=1e-5):
            return "a position's action changed when later positions changed (padding leaks)"
        return None

    def no_history():
        if getattr(state["model"], "reads_history", True):
            return None  # reading its history is every model's right
        s, a, r, t = (x.clone() for x in inputs)
        s[:, :-1] += 5.0
        a[:, :-1] = -a[:, :-1]
        r[:, :-1] += 2.0
        with torch.no_grad():
            out = state["model"](s, a, r, t)
        if not torch.allclose(out[:, -1], state["out"][:, -1], atol=1e-5):
            return "it says `reads_history = False`, but its last action changed with earlier steps"
        return None

    def last():
        with torch.no_grad():
            for n in range(1, K + 1):
                hist = [x[:, :n] for x in inputs]
                want = state["model"](*hist)[:, -1]
                got = state["model"].predict_last(*hist)
                if tuple(got.shape) != (B, ACT):
                    return f"predict_last gave {tuple(got.shape)} for n={n}, expected {(B, ACT)}"
                if not torch.allclose(got, want, atol=1e-5):
                    return f"predict_last differs from forward's last position at n={n}"
        return None

    def deterministic():
        with torch.no_grad():
            again = state["model"](*inputs)
        return None if torch.equal(again, state["out"]) else "two eval forwards differ"

    def train_step():
        from dtbench.data.sampler import Batch
        from dtbench.train.trainer import action_loss

        m = state["model"].train()
        mask = torch.ones(B, K, dtype=torch.bool)
        mask[0, 2:] = False  # a right-padded segment
        batch = Batch(*inputs, mask)
        own = getattr(m, "loss", None)
        loss = own(batch) if callable(own) else action_loss(m(*inputs), batch)
        loss.backward()
        m.eval()
        if not torch.isfinite(loss):
            return f"the training loss is {loss.item()}"
        for pname, p in m.named_parameters():
            if p.grad is not None and not torch.isfinite(p.grad).all():
                return f"the gradient of {pname} is not finite"
        return None

    def round_trip():
        from safetensors.torch import load_file, save_file

        m = state["model"]
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "model.safetensors"
            save_file({k: v.detach().contiguous() for k, v in m.state_dict().items()}, path)
            torch.manual_seed(1)  # other initial weights: the load must overwrite them all
            other = build_model(cfg).eval()
            other.load_state_dict(load_file(path))
        with torch.no_grad():
            same = torch.allclose(other(*inputs), m(*inputs), atol=1e-6)
        return None if same else "a model loaded from its safetensors gives other actions"

    for label, fn in (
        ("builds from its ModelConfig", build),
        ("forward shapes, finite", shapes),
        ("causal: later positions never reach earlier ones", causal),
        ("reads no history, where it says so", no_history),
        ("predict_last = forward's last position", last),
        ("deterministic in eval mode", deterministic),
        ("one training step: finite loss and gradients", train_step),
        ("save/load round trip (safetensors)", round_trip),
    ):
        if not check(label, fn):
            break
    return results
