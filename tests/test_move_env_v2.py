"""docs/results/seed-study-v2/move_env.py: one env's cells out of a grid, on a synthetic one."""

import fcntl
import importlib.util
import json
from pathlib import Path

import pytest

PATH = Path(__file__).parents[1] / "docs" / "results" / "seed-study-v2" / "move_env.py"
_spec = importlib.util.spec_from_file_location("move_env_v2", PATH)
move_env = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(move_env)

DONE = {"status": "done", "train_s": 3000.0, "sweep_s": 300.0, "resumed": "nothing to do"}


def grid(tmp_path: Path) -> Path:
    out = tmp_path / "grid"
    cells = {
        "walker2d-medium__dt__seed0": DONE,
        "walker2d-medium__dt__seed1": {"status": "pending"},  # trained part-way, no sweep
        "walker2d-medium__bc__seed0": {"status": "pending"},  # never begun
        "walker2d-medium-expert__dt__seed0": {**DONE, "train_s": 4000.0},
        "hopper-medium__dt__seed0": DONE,
        "halfcheetah-medium__dt__seed0": DONE,
    }
    for name in (
        "walker2d-medium__dt__seed0",
        "walker2d-medium__dt__seed1",
        "walker2d-medium-expert__dt__seed0",
        "hopper-medium__dt__seed0",
        "halfcheetah-medium__dt__seed0",
    ):
        run = out / "runs" / name
        (run / "sweep").mkdir(parents=True)
        (run / "run.json").write_text(json.dumps({"name": name}))
        (run / "sweep" / "sweep.md").write_text(f"sweep of {name}\n")
    data = {
        "walker2d-medium": {"transitions": 1000, "collect_s": 214.8},
        "walker2d-medium-expert": {"transitions": 2000, "collect_s": 671.8},
        "hopper-medium": {"transitions": 1000, "collect_s": 122.2},
    }
    (out / "study.json").write_text(
        json.dumps({"name": "seed-study-v2", "source": "x.toml", "datasets": data, "cells": cells})
    )
    return out


def test_moves_one_env_and_leaves_the_others(tmp_path, capsys):
    out, dest = grid(tmp_path), tmp_path / "walker2d-avx2"
    assert move_env.main([str(out), "walker2d", str(dest)]) == 0
    doc = json.loads((out / "study.json").read_text())
    walker = {n: c for n, c in doc["cells"].items() if n.startswith("walker2d")}
    assert len(walker) == 4 and all(c == {"status": "pending"} for c in walker.values())
    assert doc["cells"]["hopper-medium__dt__seed0"] == DONE
    assert doc["cells"]["halfcheetah-medium__dt__seed0"] == DONE
    assert sorted(doc["datasets"]) == ["hopper-medium"]
    assert doc["source"] == "x.toml"
    # the runs moved unchanged, the others stayed
    assert sorted(p.name for p in (out / "runs").iterdir()) == [
        "halfcheetah-medium__dt__seed0",
        "hopper-medium__dt__seed0",
    ]
    moved = sorted(p.name for p in (dest / "runs").iterdir())
    assert moved == [
        "walker2d-medium-expert__dt__seed0",
        "walker2d-medium__dt__seed0",
        "walker2d-medium__dt__seed1",
    ]
    sweep = dest / "runs" / "walker2d-medium__dt__seed0" / "sweep" / "sweep.md"
    assert sweep.read_text() == "sweep of walker2d-medium__dt__seed0\n"
    # the record keeps what was made and where its data came from, not the never-begun cell
    kept = json.loads((dest / "study.json").read_text())
    assert kept["cells"]["walker2d-medium-expert__dt__seed0"]["train_s"] == 4000.0
    assert kept["cells"]["walker2d-medium__dt__seed1"] == {"status": "pending"}
    assert "walker2d-medium__bc__seed0" not in kept["cells"]
    assert sorted(kept["datasets"]) == ["walker2d-medium", "walker2d-medium-expert"]
    assert kept["datasets"]["walker2d-medium-expert"]["collect_s"] == 671.8
    assert "git add -A --" in capsys.readouterr().out


def test_keep_leaves_one_level_in_the_grid(tmp_path, capsys):
    """--keep LEVEL: that level's cells, runs and dataset record stay where they are (a level
    whose data and precision the new kind of machine shares); the env's other levels move.
    A level with no cell is refused, nothing changed."""
    out, dest = grid(tmp_path), tmp_path / "walker2d-avx2"
    before = (out / "study.json").read_text()
    assert move_env.main([str(out), "walker2d", str(dest), "--keep", "medium-replay"]) == 2
    assert "--keep medium-replay: no walker2d cell" in capsys.readouterr().err
    assert (out / "study.json").read_text() == before and not dest.exists()
    assert move_env.main([str(out), "walker2d", str(dest), "--keep", "medium"]) == 0
    doc = json.loads((out / "study.json").read_text())
    assert doc["cells"]["walker2d-medium__dt__seed0"] == DONE
    assert doc["cells"]["walker2d-medium-expert__dt__seed0"] == {"status": "pending"}
    assert sorted(doc["datasets"]) == ["hopper-medium", "walker2d-medium"]
    assert (out / "runs" / "walker2d-medium__dt__seed1" / "run.json").is_file()
    assert sorted(p.name for p in (dest / "runs").iterdir()) == [
        "walker2d-medium-expert__dt__seed0"
    ]
    kept = json.loads((dest / "study.json").read_text())
    assert sorted(kept["cells"]) == ["walker2d-medium-expert__dt__seed0"]
    assert sorted(kept["datasets"]) == ["walker2d-medium-expert"]


def test_refusals_change_nothing(tmp_path, capsys):
    out, dest = grid(tmp_path), tmp_path / "walker2d-avx2"
    before = (out / "study.json").read_text()
    assert move_env.main([str(out), "ant", str(dest)]) == 2
    assert "no ant cell" in capsys.readouterr().err
    # a run of the same name already in DEST: nothing is overwritten or moved
    (dest / "runs" / "walker2d-medium__dt__seed0").mkdir(parents=True)
    assert move_env.main([str(out), "walker2d", str(dest)]) == 2
    assert "exists; nothing moved" in capsys.readouterr().err
    assert (out / "study.json").read_text() == before
    assert (out / "runs" / "walker2d-medium__dt__seed0" / "run.json").is_file()
    assert not (dest / "study.json").exists()
    assert move_env.main([str(tmp_path / "nowhere"), "walker2d", str(dest)]) == 2
    assert move_env.main([str(out), "walker2d"]) == 2


def test_refused_while_a_study_runs(tmp_path, capsys):
    out, dest = grid(tmp_path), tmp_path / "walker2d-avx2"
    with open(out / ".study.lock", "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        f.write("pid 123, started now")
        f.flush()
        assert move_env.main([str(out), "walker2d", str(dest)]) == 2
    assert "in use by a study" in capsys.readouterr().err
    assert not dest.exists()


def test_a_second_run_finishes_a_stopped_one(tmp_path):
    out, dest = grid(tmp_path), tmp_path / "walker2d-avx2"
    real = move_env.shutil.move
    calls = []

    def stop_after_one(a, b):
        if calls:
            raise KeyboardInterrupt
        calls.append(a)
        return real(a, b)

    move_env.shutil.move = stop_after_one
    try:
        with pytest.raises(KeyboardInterrupt):
            move_env.move(out, "walker2d", dest)
    finally:
        move_env.shutil.move = real
    assert move_env.main([str(out), "walker2d", str(dest)]) == 0
    assert not any(p.name.startswith("walker2d") for p in (out / "runs").iterdir())
    assert len(list((dest / "runs").iterdir())) == 3
    kept = json.loads((dest / "study.json").read_text())  # the first run's record is kept
    assert kept["cells"]["walker2d-medium__dt__seed0"] == DONE
    assert kept["cells"]["walker2d-medium-expert__dt__seed0"]["train_s"] == 4000.0
    assert sorted(kept["datasets"]) == ["walker2d-medium", "walker2d-medium-expert"]
