"""docs/results/seed-study-v2/context.py: the context-length curve from report tables."""

import importlib.util
from pathlib import Path

import pandas as pd

PATH = Path(__file__).parents[1] / "docs" / "results" / "seed-study-v2" / "context.py"
_spec = importlib.util.spec_from_file_location("context_v2", PATH)
context = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(context)


def write_tables(tmp_path, cells):
    """cells: {(dataset, label): score}; g* = score / 2 where the score is above 50."""
    s, b = [], []
    for (ds, label), m in cells.items():
        s.append(
            {
                "dataset": ds,
                "label": label,
                "seeds": 3,
                "score_mean": m,
                "score_ci_low": m - 4,
                "score_ci_high": m + 4,
            }
        )
        g = m / 2 if m > 50 else None
        b.append(
            {
                "dataset": ds,
                "label": label,
                "classification": "saturates" if g else "follows",
                "g_star": g,
                "g_star_ci_low": None if g is None else g - 2,
                "g_star_ci_high": None if g is None else g + 2,
            }
        )
    (tmp_path / "tables").mkdir()
    pd.DataFrame(s).to_csv(tmp_path / "tables" / "scores.csv", index=False)
    pd.DataFrame(b).to_csv(tmp_path / "tables" / "boundaries.csv", index=False)


def test_only_exposure_matched_dt_makes_the_curve():
    assert context.context_of("dt K=20") == 20
    assert context.context_of("dt K=5 (match_targets=20)") == 5
    assert context.context_of("dt K=5") is None  # not matched: another experiment
    assert context.context_of("dt K=20 (match_targets=20)") is None  # K=20 is plain DT
    assert context.context_of("dt K=1 (match_targets=20, ts=sinusoidal)") is None
    assert context.context_of("ddt K=1 (match_targets=20)") is None
    assert context.context_of("dt K=7 (match_targets=20)") is None


def test_the_script_prints_the_curve_per_dataset_and_what_is_missing(tmp_path):
    me, mr = "halfcheetah-medium-expert", "walker2d-medium"
    cells = {
        (me, "dt K=1 (match_targets=20)"): 40.0,
        (me, "dt K=5 (match_targets=20)"): 60.0,
        (me, "dt K=10 (match_targets=20)"): 70.0,
        (me, "dt K=20"): 80.0,
        (me, "dt K=1"): 10.0,  # unmatched K=1: not on the curve
        (me, "ddt K=20"): 90.0,
        (mr, "dt K=1 (match_targets=20)"): 30.0,  # the grid's two Ks only: no curve here
        (mr, "dt K=20"): 35.0,
    }
    write_tables(tmp_path, cells)
    text = context.main(tmp_path, fig=tmp_path / "k.png")
    assert "| halfcheetah-medium-expert | 1 | 3 | 40.0 [36.0, 44.0] | follows | – |" in text
    assert (
        "| halfcheetah-medium-expert | 20 | 3 | 80.0 [76.0, 84.0] | saturates | 40.0 [38.0, 42.0] |"
        in text
    )
    assert "10.0" not in text and "90.0" not in text and mr not in text
    assert "Not in the report: halfcheetah-medium-expert: K = 40." in text
    assert (tmp_path / "k.png").stat().st_size > 10_000


def test_a_report_without_the_ablation_says_so(tmp_path):
    write_tables(tmp_path, {("hopper-medium", "dt K=20"): 50.0, ("hopper-medium", "bc K=20"): 49.0})
    assert context.main(tmp_path).startswith("No exposure-matched context cells")
