"""Loading a run's weights and checkpoints without executing pickled code, with one-line
errors for files that are damaged or are not what they claim to be."""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path
from typing import Any

import torch

from dtbench.errors import UserError


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def read_checkpoint(path: Path, map_location: Any = "cpu") -> dict[str, Any]:
    """A checkpoint.pt, loaded weights-only: a file that needs unpickling of arbitrary
    objects is refused, not executed."""
    try:
        with warnings.catch_warnings():  # a plain pickle: torch warns, then loads or refuses it
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, AttributeError) as e:
        raise UserError(
            f"{path} is not a loadable weights-only checkpoint: {_first_line(e)}"
        ) from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "step" not in ckpt:
        raise UserError(f"{path} is not a dtbench training checkpoint (no model and step)")
    return ckpt


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    """A model.safetensors file."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(path)
    except (SafetensorError, OSError, ValueError) as e:
        raise UserError(f"{path} is damaged: {_first_line(e)}") from None
