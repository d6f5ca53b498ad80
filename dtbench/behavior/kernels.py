"""The BLAS kernels a collection ran on, and collecting on chosen ones.

The behaviour policies act through numpy matmuls (`TanhGaussianActor.numpy_policy`), which
numpy's bundled OpenBLAS runs on the kernels it picks for the processor when it loads.
Kernels written for different vector units sum in different orders, so an action's last
bit can differ, and the simulator carries that into other trajectories: the same seed,
policies and simulator collect the same data to the bit wherever OpenBLAS runs the same
kernels, and other data elsewhere. Measured with numpy 2.4.6 (OpenBLAS 0.3.31): an AMX
Xeon, an AVX-512 Xeon without bf16 and an AVX-512 EPYC of family 25 run "SkylakeX" kernels
and collect the same data; an EPYC of family 26, which this OpenBLAS does not know, falls
back to "Haswell" and collects others, and the first ones to the bit once pinned to
"SkylakeX" (docs/behavior.md, "The same data on another machine").

OpenBLAS reads the pin, OPENBLAS_CORETYPE, only when it loads, so `collect_with` runs a
collection in a fresh process with it set (`python -m dtbench.behavior.kernels`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

# an OpenBLAS core name -> the CPU flag its kernels need (/proc/cpuinfo)
KERNELS = {"SkylakeX": "avx512f", "Haswell": "avx2"}
PIN = "OPENBLAS_CORETYPE"
KERNEL_FREE = ("random", "medium-replay")  # uniform actions; cut from a shipped buffer


def blas_core() -> str | None:
    """The OpenBLAS core whose kernels numpy's matmuls run on in this process ("Haswell",
    "SkylakeX", …), or None where numpy is not built on OpenBLAS."""
    import numpy as np
    from threadpoolctl import threadpool_info

    np.ones((2, 2)) @ np.ones((2, 2))  # numpy's BLAS is loaded with numpy; to be sure
    for lib in threadpool_info():
        if lib.get("internal_api") == "openblas" and "numpy" in lib.get("filepath", ""):
            return lib.get("architecture")
    return None


def pinned_core() -> str | None:
    """The core OPENBLAS_CORETYPE pins this process to (None where it is not set), checked
    against the kernels OpenBLAS loaded: UserError where they differ. OpenBLAS does not fail
    on a pin it cannot take: it loads its own pick for a name it does not know (measured on
    an EPYC of family 26: "SkylakeX" for an unknown or empty name, where no pin loads
    "Haswell") and another name's kernels for an alias ("Zen" loads "Haswell"), so a
    collection pinned in vain would give other data than the pin's, unannounced."""
    from dtbench.errors import UserError

    pin = os.environ.get(PIN)
    if pin is None:
        return None
    core = blas_core()
    if core is None:
        raise UserError(f"{PIN}={pin!r}: numpy is not built on OpenBLAS here; unset it")
    if core.lower() != pin.lower():
        takes = ", ".join(runnable()) or "none of " + ", ".join(KERNELS)
        raise UserError(
            f"{PIN}={pin!r}: numpy's OpenBLAS runs {core} kernels here, not {pin}'s; "
            f"pin a core it takes ({takes} on this processor) or unset it"
        )
    return core


def runnable() -> list[str]:
    """The cores of KERNELS this processor can run."""
    from dtbench.device import cpu_info

    flags = set(cpu_info().get("flags", "").split())
    return [core for core, flag in KERNELS.items() if flag in flags]


def collect_with(
    core: str,
    path: Path,
    env: str,
    level: str,
    transitions: int | None,
    seed: int,
    policy_set: str,
    medium: Path | None = None,
) -> None:
    """Collect `env`-`level` into `path` (atomically) in a fresh process whose OpenBLAS runs
    `core`'s kernels, as `build_dataset` with these arguments would; `medium`: the medium
    dataset file medium-expert may take its first half from. RuntimeError if the process
    fails or OpenBLAS does not take the pin."""
    args = dict(
        path=str(path),
        env=env,
        level=level,
        transitions=transitions,
        seed=seed,
        policy_set=policy_set,
        medium=None if medium is None else str(medium),
        core=core,
    )
    run = subprocess.run(
        [sys.executable, "-m", "dtbench.behavior.kernels", json.dumps(args)],
        env={**os.environ, PIN: core},
        capture_output=True,
        text=True,
    )
    if run.returncode != 0:
        last = (run.stderr.strip().splitlines() or [f"exit code {run.returncode}"])[-1]
        raise RuntimeError(f"collecting {env}-{level} on OpenBLAS {core} kernels: {last}")


def _main(argv: list[str]) -> int:
    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import load, save
    from dtbench.envs import get_env

    a = json.loads(argv[0])
    if blas_core() != a["core"]:  # e.g. a processor without the kernels' instructions
        print(f"OpenBLAS runs {blas_core()} kernels here, not {a['core']}", file=sys.stderr)
        return 3
    medium = load(a["medium"]) if a["medium"] else None
    t = build_dataset(
        get_env(a["env"]),
        a["level"],
        a["transitions"],
        seed=a["seed"],
        policy_set=a["policy_set"],
        medium=medium,
    )
    save(t, a["path"])
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
