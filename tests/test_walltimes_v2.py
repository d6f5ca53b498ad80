"""docs/results/seed-study-v2/walltimes.py: the wall-time tables on a synthetic study."""

import importlib.util
import json
from pathlib import Path

PATH = Path(__file__).parents[1] / "docs" / "results" / "seed-study-v2" / "walltimes.py"
_spec = importlib.util.spec_from_file_location("walltimes_v2", PATH)
walltimes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(walltimes)

AMX = {"cpu": "Xeon", "cpu_id": "family 6 model 143", "isa": "amx"}
EPYC = {"cpu": "AMD EPYC", "cpu_id": "family 25 model 17", "isa": "avx512f"}
AVX2 = {"cpu": "AMD EPYC", "cpu_id": "family 25 model 1", "isa": "avx2"}


def study(tmp_path: Path) -> Path:
    out = tmp_path / "grid"
    cells = {
        # hopper dt: three seeds done, one left; two precisions among the done (flagged)
        "hopper-medium__dt__seed0": (1000.0, 100.0, "bf16 autocast", AMX),
        "hopper-medium__dt__seed1": (3000.0, 300.0, "bf16 autocast", AMX),
        "hopper-medium__dt__seed2": (2000.0, 200.0, "fp32", EPYC),
        "hopper-medium__dt__seed3": None,
        "hopper-medium__bc__seed0": None,  # a configuration with no done cell anywhere
        "walker2d-medium__dt__seed0": (4000.0, 400.0, "fp32", EPYC),
        # bf16 on emulated matmuls (a CPU without bf16 hardware): tabled apart
        "walker2d-medium__rvs__seed0": (900.0, 90.0, "bf16 autocast", AVX2),
    }
    state = {}
    for name, c in cells.items():
        if c is None:
            state[name] = {"status": "pending"}
            continue
        train, sweep, precision, m = c
        state[name] = {"status": "done", "train_s": train, "sweep_s": sweep}
        run = out / "runs" / name
        run.mkdir(parents=True)
        meta = {"precision": precision, "machine": m}
        if m is AVX2:
            meta["bf16_kernels"] = "emulated"
        (run / "run.json").write_text(json.dumps(meta))
    data = {"hopper-medium": {"transitions": 1000, "collect_s": 12.34}}
    doc = {"name": "seed-study-v2", "cells": state, "datasets": data}
    (out / "study.json").write_text(json.dumps(doc))
    return out


def row(text: str, *start: str) -> list[str]:
    prefix = "| " + " | ".join(start) + " |"
    (line,) = [ln for ln in text.splitlines() if ln.startswith(prefix)]
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_tables_give_medians_ranges_hours_and_what_is_left(tmp_path):
    text = walltimes.tables(study(tmp_path))
    assert "5 of 7 cells done" in text
    dt = row(text, "hopper", "dt")
    assert dt[2] == "3" and dt[4] == "2,000 (1,000–3,000)" and dt[5] == "200 (100–300)"
    assert dt[6] == f"{6600 / 3600:.1f}"
    # a configuration made in two precisions says so, with its counts: it must not read as one
    assert "bf16 autocast on Xeon (family 6 model 143, amx) (2)" in dt[3]
    assert "fp32 on AMD EPYC (family 25 model 17, avx512f) (1)" in dt[3]
    assert row(text, "walker2d", "dt")[4] == "4,000"  # one cell: no range
    rvs = "bf16 autocast (emulated bf16 matmuls) on AMD EPYC (family 25 model 1, avx2)"
    assert row(text, "walker2d", "rvs")[3].startswith(rvs)
    assert "emulated" not in dt[3]
    # left: hopper's dt seed3 at the median of its done cells, 2,200 s; bc has nothing to go by
    left = row(text, "hopper", f"{6600 / 3600:.1f}")
    assert left[2] == "2" and left[3] == f"{2200 / 3600:.1f} + 1 cells unknown"
    assert row(text, "walker2d", f"{5390 / 3600:.1f}")[2:] == ["0", "0.0"]
    assert row(text, "hopper-medium")[1:] == ["1,000", "12.3"]


def test_out_is_written_whole_and_a_folder_without_a_study_is_refused(tmp_path, capsys):
    out = study(tmp_path)
    target = tmp_path / "walltimes.md"
    target.write_text("old")
    assert walltimes.main([str(out), "--out", str(target)]) == 0
    assert target.read_text().startswith("# seed-study-v2: measured wall times")
    assert not list(tmp_path.glob("*.tmp"))
    assert walltimes.main([str(tmp_path), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "holds no study.json" in err and err.count("\n") == 1
    assert target.read_text().startswith("# seed-study-v2")  # kept
    assert walltimes.main([str(out), "--out"]) == 2


def test_by_default_a_moved_env_is_tabled_once_its_folder_exists(tmp_path, monkeypatch, capsys):
    out = study(tmp_path)
    moved = tmp_path / "walker2d-avx2"
    monkeypatch.setattr(walltimes, "DEFAULT", [out])
    monkeypatch.setattr(walltimes, "MOVED", [moved, tmp_path / "hopper-amx"])
    assert walltimes.main([]) == 0
    assert "walker2d-avx2" not in capsys.readouterr().out
    moved.mkdir()
    (moved / "study.json").write_text((out / "study.json").read_text())
    assert walltimes.main([]) == 0
    text = capsys.readouterr().out
    assert "## `walker2d-avx2/`" in text and "hopper-amx" not in text
