"""docs/results/seed-study-v2/budget.py: the budget rule on synthetic report tables."""

import importlib.util
from pathlib import Path

import pandas as pd

PATH = Path(__file__).parents[1] / "docs" / "results" / "seed-study-v2" / "budget.py"
_spec = importlib.util.spec_from_file_location("budget_v2", PATH)
budget = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(budget)

STEPS = (3000, 6000, 12000, 24000)


def tables(score, g_star, half=3.0):
    """scores/boundaries for dt and ddt on one dataset; score(step), g_star(step)."""
    srows, brows = [], []
    for model in ("dt K=20", "ddt K=20"):
        for s in STEPS:
            label = model if s == 24000 else f"{model} (weights=step {s})"
            m, g = score(s), g_star(s)
            srows.append(
                {
                    "dataset": "hopper-medium-replay",
                    "label": label,
                    "seeds": 3,
                    "score_mean": m,
                    "score_ci_low": m - half,
                    "score_ci_high": m + half,
                }
            )
            brows.append(
                {
                    "dataset": "hopper-medium-replay",
                    "label": label,
                    "classification": "saturates" if g is not None else "follows",
                    "g_star": g,
                    "g_star_ci_low": None if g is None else g - half,
                    "g_star_ci_high": None if g is None else g + half,
                }
            )
    return pd.DataFrame(srows), pd.DataFrame(brows)


def decide(score, g_star):
    rows = budget.budget_rows(*tables(score, g_star), 24000)
    return budget.decide(rows)[0]


def test_the_budget_is_where_nothing_moves_any_more():
    # rises until 6k, then flat: 6k is the smallest budget whose estimate the next contains
    assert decide(lambda s: min(s, 6000) / 100, lambda s: 40.0) == 6000


def test_a_quiet_step_before_a_move_is_not_the_budget():
    # flat 3k → 6k, a step up at 12k, flat to 24k: the estimates stop moving only at 12k
    assert decide(lambda s: 90.0 if s >= 12000 else 70.0, lambda s: 40.0) == 12000
    # a collapse at 12k moves twice: no budget below the largest, however quiet 3k → 6k
    assert decide(lambda s: 30.0 if s == 12000 else 70.0, lambda s: 40.0) is None


def test_a_score_still_rising_at_the_largest_budget_gives_none():
    assert decide(lambda s: s / 300, lambda s: 40.0) is None  # 10, 20, 40, 80


def test_g_star_moving_or_appearing_counts_as_a_move():
    assert decide(lambda s: 50.0, lambda s: s / 200) is None  # g* 15, 30, 60, 120
    # a boundary at 3k that is gone from 6k on: moves at 3k, stable after
    assert decide(lambda s: 50.0, lambda s: 40.0 if s == 3000 else None) == 6000


def test_the_script_prints_the_table_and_the_verdict(tmp_path):
    s, b = tables(lambda s: s / 300, lambda s: 40.0)
    (tmp_path / "tables").mkdir()
    s.to_csv(tmp_path / "tables" / "scores.csv", index=False)
    b.to_csv(tmp_path / "tables" / "boundaries.csv", index=False)
    text = budget.main(tmp_path, fig=tmp_path / "budget.png")
    assert "| hopper-medium-replay | dt K=20 | 3,000 | 3 | 10.0 [7.0, 13.0] | saturates |" in text
    assert "**Budget: not shown.**" in text and "12,000 → 24,000: moves" in text
    assert (tmp_path / "budget.png").stat().st_size > 10_000


def test_the_scripts_refuse_a_folder_that_is_no_report_in_one_line(tmp_path):
    import subprocess
    import sys

    for script in ("budget.py", "context.py", "claims.py"):
        r = subprocess.run(
            [sys.executable, str(PATH.with_name(script)), str(tmp_path)],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2 and r.stdout == "", (script, r.stderr)
        assert r.stderr.strip().count("\n") == 0 and "is not a dtbench report" in r.stderr


def test_the_grid_cost_counts_every_cell_and_grows_with_the_budget():
    spec = importlib.util.spec_from_file_location("cost_v2", PATH.with_name("cost.py"))
    cost = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cost)
    from dtbench.study.spec import load_study

    n = len(load_study("seed-study-v2").cells)
    rows = [
        r
        for r in cost.main([6000, 12000]).splitlines()
        if r.startswith("| 6,000") or r.startswith("| 12,000")
    ]
    (c6, h6), (c12, h12) = ([int(r.split("|")[2]), float(r.split("|")[3])] for r in rows)
    assert c6 == c12 == n and h6 < h12 < 2 * h6  # training doubles, sweeps do not
    r, per = cost.rates()
    assert r["ddt"] > r["dt"] > r["gated"] and per > 0  # measured: DDT is the cheaper


def test_the_scripts_refuse_bad_arguments_with_their_usage_line(tmp_path):
    import subprocess
    import sys

    for script in ("budget.py", "context.py"):
        for args in ([], [str(tmp_path), "--figure"], [str(tmp_path), str(tmp_path)]):
            r = subprocess.run(
                [sys.executable, str(PATH.with_name(script)), *args],
                capture_output=True,
                text=True,
            )
            assert r.returncode == 2 and r.stdout == "", (script, args, r.stderr)
            assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("usage:")
