"""The BLAS kernels a collection ran on, and collecting on chosen ones (behavior.kernels)."""

import pytest

from dtbench.behavior import kernels
from dtbench.behavior.levels import build_dataset
from dtbench.data.format import load
from dtbench.envs import get_env
from dtbench.train.rundir import content_fingerprint

HERE = kernels.blas_core()
needs_openblas = pytest.mark.skipif(HERE is None, reason="numpy is not built on OpenBLAS here")


@needs_openblas
def test_the_kernels_decide_the_data_and_a_pin_reproduces_them(tmp_path):
    """The same seed collects the same data on the same kernels, in this process or in a fresh
    one pinned to them, and other data on other kernels; the dataset names its kernels."""
    here = build_dataset(get_env("hopper"), "medium", 2000, seed=0)
    assert here.attrs["blas_core"] == HERE
    pinned = tmp_path / "pinned.hdf5"
    kernels.collect_with(HERE, pinned, "hopper", "medium", 2000, 0, "d4rl-match")
    again = load(pinned)
    assert again.attrs["blas_core"] == HERE
    assert content_fingerprint(again) == content_fingerprint(here)
    other = [c for c in kernels.runnable() if c != HERE]
    if not other:
        pytest.skip(f"this processor runs no kernels of {list(kernels.KERNELS)} but {HERE}'s")
    kernels.collect_with(other[0], pinned, "hopper", "medium", 2000, 0, "d4rl-match")
    elsewhere = load(pinned)
    assert elsewhere.attrs["blas_core"] == other[0]
    assert content_fingerprint(elsewhere) != content_fingerprint(here)


@needs_openblas
def test_a_pin_that_openblas_does_not_take_is_an_error_and_writes_nothing(tmp_path):
    path = tmp_path / "x.hdf5"
    with pytest.raises(RuntimeError, match="not NoSuchCore"):
        kernels.collect_with("NoSuchCore", path, "hopper", "medium", 200, 0, "d4rl-match")
    assert not path.exists()


def test_a_medium_dataset_is_medium_experts_first_half_only_on_the_same_kernels():
    """medium-expert takes a fresh medium dataset as its first half when rolling it out again
    would give the same arrays, which needs the same kernels as well as the same seed."""
    from dtbench.behavior.levels import _same_medium

    env = get_env("hopper")
    medium = build_dataset(env, "medium", 400, seed=0)
    attrs = {k: medium.attrs.get(k) for k in ("seed", "num_envs", "policy_set")}
    attrs.update(policy_card_sha256=medium.attrs["policy_card_sha256"])
    assert _same_medium(medium, env, 400, {**attrs, "blas_core": medium.attrs.get("blas_core")})
    assert not _same_medium(medium, env, 400, {**attrs, "blas_core": "SomeOtherCore"})
