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


NAMES = [f"hopper-medium-replay__{m}" for m in ("a__seed0", "b__seed0", "c__seed0", "c__seed1")]


def cell(run: Path, prec: str, scores: dict[str, np.ndarray], target: float = 3600.0) -> None:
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
                "target": [target] * n + [1000.0] * n,
                "seed": list(range(n)) * 2,
                "normalized": list(s) + [0.0] * n,
            }
        ).to_csv(run / folder / "episodes.csv", index=False)


def study(tmp_path, shift: float, names=NAMES, control="precision", target=3600.0) -> Path:
    """Four pairs whose bf16 twin scores `shift` (± a little) above its fp32 one."""
    rng = np.random.default_rng(1)
    for i, name in enumerate(names):
        base = rng.normal(60, 15, 20)
        folders = ("sweep", "sweep-step6000", "sweep-step3000")
        cell(tmp_path / "grid/runs" / name, "bf16 autocast", dict.fromkeys(folders, base), target)
        fp32 = base - shift - (i - 1.5) * 0.5
        cell(tmp_path / control / "runs" / name, "fp32", dict.fromkeys(folders, fp32), target)
    return tmp_path


@pytest.mark.parametrize(
    "shift, verdict", [(0.0, "interchangeable"), (20.0, "not interchangeable")]
)
def test_the_rule_says_no_when_the_precisions_differ(tmp_path, shift, verdict):
    out = precision.main(study(tmp_path, shift))
    assert f"**{verdict}**" in out
    row = next(r for r in out.splitlines() if r.startswith(f"| {NAMES[0]} | final"))
    assert f"{shift - 0.75:+.1f} [" in row  # bf16 − fp32, paired by reset seed


def test_a_noisy_difference_is_not_shown(tmp_path):
    root = study(tmp_path, 0.0)
    for i, name in enumerate(NAMES):  # ±15 apart
        e = root / "precision/runs" / name / "sweep" / "episodes.csv"
        df = pd.read_csv(e)
        df.loc[df.target == 3600.0, "normalized"] += 15.0 * (-1) ** i
        df.to_csv(e, index=False)
    assert "**not shown**" in precision.main(root)


def test_a_twin_that_is_not_fp32_is_refused(tmp_path):
    root = study(tmp_path, 0.0)
    (root / "precision/runs" / NAMES[0] / "run.json").write_text(
        json.dumps({"precision": "bf16 autocast"})
    )
    with pytest.raises(SystemExit, match="not fp32"):
        precision.main(root)


def test_each_control_has_its_own_verdict_at_its_envs_headline(tmp_path):
    """precision-halfcheetah/ is decided apart from precision/, at halfcheetah's headline
    target (12,000): a 20-point gap there says no while hopper's pairs agree."""
    cheetah = [n.replace("hopper-medium-replay", "halfcheetah-medium") for n in NAMES]
    study(tmp_path, 0.0)
    study(tmp_path, 20.0, cheetah, "precision-halfcheetah", target=12000.0)
    out = precision.main(tmp_path)
    hopper, cheetah_part = out.split("## precision-halfcheetah/")
    assert "**interchangeable**" in hopper and "not interchangeable" not in hopper
    assert "**not interchangeable**" in cheetah_part
    row = next(r for r in cheetah_part.splitlines() if r.startswith(f"| {cheetah[0]} | final"))
    assert f"{20.0 - 0.75:+.1f} [" in row
    # a control whose grid twins are not swept yet: no verdict
    for name in cheetah:
        (tmp_path / "grid/runs" / name / "sweep" / "sweep.json").unlink()
    assert "0 pair(s) with a swept grid twin so far" in precision.main(tmp_path)
