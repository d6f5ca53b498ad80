"""What every artifact records about how it was made."""

from __future__ import annotations

import datetime as _dt
import shlex
import sys
from importlib import metadata

_PACKAGES = ("torch", "gymnasium", "mujoco", "h5py", "numpy", "minari")
# the packages that decide what an env step or a policy's action gives: a replay, a
# measured return or a learner's trajectory is exact only under the same versions of these
SIMULATION_PACKAGES = ("gymnasium", "mujoco", "numpy", "torch")


def package_versions() -> dict[str, str]:
    """Versions of the packages that decide what a dataset or run contains."""
    from dtbench import __version__

    out = {"dtbench": __version__, "python": sys.version.split()[0]}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def simulation_versions() -> dict[str, str]:
    v = package_versions()
    return {k: v[k] for k in SIMULATION_PACKAGES}


def machine() -> dict[str, str | bool | None]:
    """The processor a run was made on. torch's CPU kernels round differently on different
    instruction sets (AVX2, AVX-512, AMX), and bf16 autocast is on only where CUDA, AMX or
    AVX-512 BF16 makes it fast (dtbench.device): a run, or a collected dataset, is bit-exact
    only on the same kind of machine."""
    import platform

    import torch

    from dtbench.device import cpu_has_amx, cpu_info

    info = cpu_info()
    cpu = info.get("model name", platform.processor() or platform.machine())
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    out = {"cpu": cpu, "amx": cpu_has_amx(), "gpu": gpu}
    # one model name ("AMD EPYC") covers processors that collect different data: the
    # family/model and the widest vector unit tell them apart
    if "cpu family" in info:
        out["cpu_id"] = f"family {info['cpu family']} model {info.get('model', '?')}"
    if "flags" in info:
        flags = set(info["flags"].split())
        out["isa"] = next((i for i in ("amx_bf16", "avx512f", "avx2") if i in flags), "other")
    return out


def command_line() -> str:
    return shlex.join(["dtbench", *sys.argv[1:]]) if sys.argv else "dtbench"


def utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
