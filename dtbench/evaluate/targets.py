"""Target-return specs, in one unit: D4RL-normalized scores (0 = random, 100 = expert).

- `start:stop:count`: `count` normalized scores from start to stop, e.g. `0:120:13`;
- `a,b,c`: normalized scores, e.g. `50,100`;
- `raw:...`: the same forms in raw returns, e.g. `raw:3600,1800` or `raw:0:3600:7`;
- `paper`: the DT paper's targets for the env (hopper 3600, 1800; halfcheetah 12000, 6000;
  walker2d 5000, 2500), raw: one spec for a study over several envs;
- `A+B`: the union of several specs, e.g. `0:120:7+paper` (a grid and the DT paper's
  targets);
- None: the default grid, `DEFAULT_GRID` returns from the dataset's lowest to 1.2× its
  highest episode return, plus its highest return itself and the DT paper's targets for the
  env (the report's declared score points).

A target far outside [random, 2 × expert] (normalized −50 to 250) is refused: it is almost
always a raw return written without `raw:`, or a fraction written for a percentage.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from dtbench.errors import UserError

if TYPE_CHECKING:  # the CLI reads HELP from here while building --help: keep imports light
    import numpy as np

    from dtbench.envs import EnvInfo

DEFAULT_GRID = 10
PAPER = "paper"  # the DT paper's targets for the env (EnvInfo.dt_targets)
NORMALIZED_LIMITS = (-50.0, 250.0)
_NUM = r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
HELP = (
    "normalized scores (0 = random, 100 = expert): a range start:stop:count like 0:120:13 "
    "or a list like 50,100; raw returns marked raw:, like raw:3600,1800; paper: the DT "
    "paper's targets for the env; unions with +, like 0:120:7+paper "
    "[default: 10 from the dataset's lowest to 1.2× its best return, + the DT paper's targets]"
)


def _numbers(spec: str, body: str) -> np.ndarray:
    import numpy as np

    if ":" in body:
        parts = body.split(":")
        if len(parts) != 3 or not all(re.fullmatch(_NUM, p.strip()) for p in parts):
            raise UserError(f"--targets '{spec}': a range is start:stop:count, e.g. 0:120:13")
        start, stop, count = (float(p) for p in parts)
        if count != int(count) or count < 1:
            raise UserError(f"--targets '{spec}': count must be a positive integer")
        return np.linspace(start, stop, int(count))
    items = [s.strip() for s in body.split(",")]
    if not body.strip() or not all(re.fullmatch(_NUM, s) for s in items):
        raise UserError(
            f"--targets '{spec}': give normalized scores like 0:120:13 or 50,100, "
            "or raw returns like raw:3600,1800"
        )
    return np.array([float(s) for s in items])


def _parts(spec: str) -> list[tuple[bool, str]]:
    """(raw?, body) of each `+`-joined part."""
    parts = []
    for part in spec.split("+"):
        body = part.strip()
        if not body:
            raise UserError(f"--targets '{spec}': an empty part between '+'")
        parts.append((body.startswith("raw:"), body[4:] if body.startswith("raw:") else body))
    return parts


def check_spec(spec: str | None) -> None:
    """Syntax only (no env needed): what a study checks before it runs anything."""
    if spec is None:
        return
    if not isinstance(spec, str) or not spec.strip():
        raise UserError("--targets is empty: leave it out for the default grid")
    for raw, body in _parts(spec.strip()):
        if not (body == PAPER and not raw):
            _numbers(spec, body)


def parse_targets(spec: str | None, env: EnvInfo, data_min: float, data_max: float) -> np.ndarray:
    """Raw target returns from SPEC (see the module docstring)."""
    import numpy as np

    if spec is None:
        grid = np.linspace(data_min, 1.2 * data_max, DEFAULT_GRID)
        extra = [data_max, *env.dt_targets]  # the report's declared score points
        return np.unique(np.round(np.concatenate([grid, extra]), 6))
    check_spec(spec)
    chunks = []
    for raw, body in _parts(spec.strip()):
        if body == PAPER and not raw:
            chunks.append(np.array(env.dt_targets, float))
            continue
        values = _numbers(spec, body)
        chunks.append(values if raw else env.ref_min + values / 100.0 * (env.ref_max - env.ref_min))
    returns = np.concatenate(chunks)
    if len(chunks) > 1:  # a union: sorted, each target once
        returns = np.unique(np.round(returns, 6))
    norm = env.normalize(returns)
    lo, hi = NORMALIZED_LIMITS
    bad = norm[(norm < lo) | (norm > hi)]
    if len(bad):
        hint = (
            "" if spec.strip().startswith("raw:") else f"; for raw returns write raw:{spec.strip()}"
        )
        raise UserError(
            f"--targets '{spec}': {env.name} target {float(bad[0]):,.0f} normalized is far "
            f"outside [random, 2 × expert] ({lo:.0f} to {hi:.0f} normalized){hint}"
        )
    return returns
