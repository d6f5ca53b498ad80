"""Shared fixtures: a tiny collected dataset and an in-process CLI runner."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest


class CliResult:
    def __init__(self, code: int, out: str, err: str) -> None:
        self.code, self.out, self.err = code, out, err


@pytest.fixture
def cli(capsys, monkeypatch, tmp_path):
    """Run `dtbench ARGS...` in this process; returns exit code and captured output."""
    from dtbench.cli import main

    monkeypatch.setenv("DTBENCH_HOME", str(tmp_path / "home"))

    def run(*args: str) -> CliResult:
        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", ["dtbench", *map(str, args)])
        code = 0
        try:
            main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return run


@pytest.fixture(scope="session")
def hopper_random(tmp_path_factory) -> Path:
    """A 3000-transition hopper random dataset, made once per test session."""
    from dtbench.behavior.levels import build_dataset
    from dtbench.data.format import save
    from dtbench.envs import get_env

    path = tmp_path_factory.mktemp("data") / "hopper-random.hdf5"
    save(build_dataset(get_env("hopper"), "random", 3000, seed=0, num_envs=4), path)
    return path


@pytest.fixture(scope="session")
def smoke_runs(hopper_random, tmp_path_factory) -> dict:
    """One finished smoke run per model on the hopper random dataset."""
    from dtbench.train.config import resolve_config
    from dtbench.train.trainer import start_run

    root = tmp_path_factory.mktemp("runs")
    runs = {}
    for model in ("dt", "ddt", "bc", "rvs"):
        cfg = resolve_config("smoke", model, 11, 3, {"steps": 20, "bf16": "off"})
        tr, _ = start_run(hopper_random, cfg, root / model)
        tr.finish(tr.train())
        runs[model] = root / model
    return runs
