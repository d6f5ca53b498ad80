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


@needs_openblas
def test_collect_refuses_a_pin_that_openblas_did_not_take_and_names_the_kernels(
    cli, tmp_path, monkeypatch
):
    """OpenBLAS loads its own pick for a pin it does not know: `dtbench collect` under such a
    pin is refused before it collects (exit 2, nothing written), a pin it took collects and
    says on which kernels, and a level no kernels act on is not concerned."""
    out = tmp_path / "m.hdf5"
    monkeypatch.setenv(kernels.PIN, "NoSuchCore")
    r = cli("collect", "hopper", "medium", "-n", 200, "--out", out)
    assert r.code == 2 and f"numpy's OpenBLAS runs {HERE} kernels here" in r.err, r.err
    assert "not NoSuchCore's" in r.err and not out.exists()
    assert cli("collect", "hopper", "random", "-n", 200, "--out", out).code == 0
    monkeypatch.setenv(kernels.PIN, HERE.lower())  # OpenBLAS reads the name in any case
    r = cli("collect", "hopper", "medium", "-n", 200, "--out", out, "--force")
    assert r.code == 0 and f"on OpenBLAS {HERE} kernels" in r.err, r.err
    assert load(out).attrs["blas_core"] == HERE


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
