"""Every place dtbench reads from or writes to by default, in one module.

- `home()`: $DTBENCH_HOME, else ~/.dtbench: generated datasets, behaviour learners, retrained
  policies.
- `policies_root()`: the shipped behaviour policy sets (SET/ENV/): the package's own copy
  (a wheel carries it as package data), else the checkout's datasets/policies.
- `policy_set_dir(SET)`: one set's folder of ENV/ cards; $DTBENCH_POLICIES names a custom
  set's folder instead (what `collect --retrain` writes).
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def home() -> Path:
    """$DTBENCH_HOME, else ~/.dtbench."""
    return Path(os.environ.get("DTBENCH_HOME") or Path.home() / ".dtbench")


def data_home() -> Path:
    """Where datasets go when --out is not given."""
    return home() / "datasets"


def default_dataset_path(env_name: str, level: str) -> Path:
    return data_home() / f"{env_name}-{level}-v5.hdf5"


def behavior_dir(env_name: str, seed: int, suffix: str = "") -> Path:
    """A SAC behaviour learner's directory: $DTBENCH_HOME/behavior/ENV-seedS[SUFFIX]."""
    return home() / "behavior" / f"{env_name}-seed{seed}{suffix}"


def retrained_policies() -> Path:
    """Where `collect --retrain` writes the policies it selects."""
    return home() / "policies"


def default_run_dir(name: str) -> Path:
    return Path("runs") / name


def default_study_dir(name: str) -> Path:
    return Path("studies") / name


def policy_set_dir(policy_set: str) -> Path:
    """The folder of one policy set's ENV/ cards: $DTBENCH_POLICIES when set (a custom set),
    else the shipped set's."""
    env = os.environ.get("DTBENCH_POLICIES")
    return Path(env) if env else policies_root() / policy_set


def policies_root() -> Path:
    """The shipped behaviour policy sets: the installed package's data, or the checkout's
    datasets/policies."""
    for root in (_PACKAGE / "_data" / "policies", _PACKAGE.parent / "datasets" / "policies"):
        if root.is_dir():
            return root
    return _PACKAGE.parent / "datasets" / "policies"


def studies_root() -> Path:
    """The shipped study files (package data)."""
    return _PACKAGE / "studies"
