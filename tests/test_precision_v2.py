"""docs/results/seed-study-v2/precision.py: bf16 against fp32 twins, and its rule."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

PATH = Path(__file__).parents[1] / "docs" / "results" / "seed-study-v2" / "precision.py"
_spec = importlib.util.spec_from_file_location("precision_v2", PATH)
precision = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(precision)


def cell(run: Path, prec: str, scores: dict[str, np.ndarray]) -> None:
    """A finished cell: run.json, metrics.csv and, per sweep folder, its episodes at the
    headline target (normalized = the given scores, reset seeds 0..n-1) and at another."""
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"precision": prec}))
    pd.DataFrame({"step": [100, 200], "loss": [1.0, 0.5]}).to_csv(run / "metrics.csv", index=False)
    for folder, s in scores.items():
        (run / folder).mkdir()
        (run / folder / "sweep.json").write_text("{}")
        n = len(s)
        pd.DataFrame(
            {
                "target": [3600.0] * n + [1000.0] * n,
                "seed": list(range(n)) * 2,
                "normalized": list(s) + [0.0] * n,
            }
        ).to_csv(run / folder / "episodes.csv", index=False)


def study(tmp_path, shift: float) -> Path:
    """Four pairs whose bf16 twin scores `shift` (± a little) above its fp32 one."""
    rng = np.random.default_rng(1)
    for i, name in enumerate(["a__seed0", "b__seed0", "c__seed0", "c__seed1"]):
        base = rng.normal(60, 15, 20)
        folders = ("sweep", "sweep-step6000", "sweep-step3000")
        cell(tmp_path / "grid/runs" / name, "bf16 autocast", dict.fromkeys(folders, base))
        fp32 = base - shift - (i - 1.5) * 0.5
        cell(tmp_path / "precision/runs" / name, "fp32", dict.fromkeys(folders, fp32))
    return tmp_path


@pytest.mark.parametrize(
    "shift, verdict", [(0.0, "interchangeable"), (20.0, "not interchangeable")]
)
def test_the_rule_says_no_when_the_precisions_differ(tmp_path, shift, verdict):
    out = precision.main(study(tmp_path, shift))
    assert f"**{verdict}**" in out
    row = next(r for r in out.splitlines() if r.startswith("| a__seed0 | final"))
    assert f"{shift - 0.75:+.1f} [" in row  # bf16 − fp32, paired by reset seed


def test_a_noisy_difference_is_not_shown(tmp_path):
    root = study(tmp_path, 0.0)
    for i, name in enumerate(["a__seed0", "b__seed0", "c__seed0", "c__seed1"]):  # ±15 apart
        e = root / "precision/runs" / name / "sweep" / "episodes.csv"
        df = pd.read_csv(e)
        df.loc[df.target == 3600.0, "normalized"] += 15.0 * (-1) ** i
        df.to_csv(e, index=False)
    assert "**not shown**" in precision.main(root)


def test_a_twin_that_is_not_fp32_is_refused(tmp_path):
    root = study(tmp_path, 0.0)
    (root / "precision/runs/a__seed0/run.json").write_text(
        json.dumps({"precision": "bf16 autocast"})
    )
    with pytest.raises(SystemExit, match="not fp32"):
        precision.main(root)
