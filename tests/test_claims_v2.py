"""docs/results/seed-study-v2/claims.py: every rule on synthetic tables where it must say
"reproduces", and where it must say "does not reproduce"; then the script on a real report."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

PATH = Path(__file__).parents[1] / "docs" / "results" / "seed-study-v2" / "claims.py"
_spec = importlib.util.spec_from_file_location("claims_v2", PATH)
claims = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(claims)

LABEL = {
    "dt": "dt K=20",
    "ddt": "ddt K=20",
    "ddt linear head": "ddt K=20 (head=1)",
    "dt K=1 matched": "dt K=1 (match_targets=20)",
    "bc": "bc K=20",
    "rvs": "rvs (mlp_width=1024, mlp_layers=2)",
    "edt": "edt K=20",
    "dt sinusoidal": "dt K=20 (ts=sinusoidal)",
    "dt gated": "dt K=20 (res=gated)",
}
ENVS = ("hopper", "halfcheetah", "walker2d")
DATASETS = [f"{e}-{lv}" for e in ENVS for lv in claims.LEVELS]


def curve_row(ds, role, **kw):
    row = {
        "dataset": ds,
        "label": LABEL[role],
        "classification": "saturates",
        "shape": "hinge",
        "slope": 0.5,
        "slope_ci_low": 0.3,
        "slope_ci_high": 0.7,
        "spearman": 0.9,
        "r2": 0.95,
        "g_star": 60.0,
        "g_star_ci_low": 50.0,
        "g_star_ci_high": 70.0,
        "g_star_of_dataset_best": 1.0,
        "g_star_of_max_target": 0.5,
        "rising_slope": 1.0,
        "rise": 30.0,
        "rise_ci_low": 20.0,
        "rise_ci_high": 40.0,
        "data_spread": 30.0,
    }
    return {**row, **kw}


def make(diffs=None, curves=None, scores=None) -> "claims.Tables":
    """Tables from {(dataset, role A, role B): (diff, lo, hi[, speed A/B])},
    {(dataset, role): boundary overrides}, {(dataset, role): (mean, std, seeds)}."""
    comps = []
    for (ds, a, b), v in (diffs or {}).items():
        d, lo, hi, *speed = v
        comps.append(
            {
                "dataset": ds,
                "a": LABEL[a],
                "b": LABEL[b],
                "diff": d,
                "ci_low": lo,
                "ci_high": hi,
                "score_a": 50.0 + d,
                "score_b": 50.0,
                "seeds_a": 5,
                "seeds_b": 5,
                "train_speed_ratio": speed[0] if speed else 1.5,
            }
        )
    bounds = [curve_row(ds, role, **kw) for (ds, role), kw in (curves or {}).items()]
    srows = [
        {
            "dataset": ds,
            "label": LABEL[role],
            "seeds": n,
            "score_mean": m,
            "score_std": sd,
            "score_ci_low": m - 5,
            "score_ci_high": m + 5,
        }
        for (ds, role), (m, sd, n) in (scores or {}).items()
    ]
    seen = {r["dataset"] for r in srows} | {r["dataset"] for r in bounds}
    seen |= {r["dataset"] for r in comps}
    for ds in seen:  # every dataset has a DT score row, as a report would
        if not any(r["dataset"] == ds and r["label"] == "dt K=20" for r in srows):
            srows.append(
                {
                    "dataset": ds,
                    "label": "dt K=20",
                    "seeds": 5,
                    "score_mean": 50.0,
                    "score_std": 5.0,
                    "score_ci_low": 45.0,
                    "score_ci_high": 55.0,
                }
            )
    comps_cols = ["dataset", "a", "b", "diff", "ci_low", "ci_high", "score_a", "score_b"]
    comps_cols += ["seeds_a", "seeds_b", "train_speed_ratio"]
    return claims.Tables(
        pd.DataFrame(srows),
        pd.DataFrame(bounds, columns=list(curve_row("x", "dt"))),
        pd.DataFrame(comps, columns=comps_cols),
    )


def verdict(t, check, env="hopper"):
    got = check(t, env)
    assert got is not None, "the check found no cells"
    return got[1]


# --- claim 3: medium barely reacts, like BC ----------------------------------------------


@pytest.mark.parametrize(
    "rise, cls, vs_bc, want",
    [
        ((-2, 3), "ignores", (-2, 2), "reproduces"),
        ((8, 20), "follows", (-2, 2), "does not reproduce"),  # DT follows the target
        ((-2, 3), "ignores", (6, 12), "does not reproduce"),  # and differs from BC
        ((-2, 3), "cannot tell", (-2, 2), "inconclusive"),  # data too narrow to test
        ((-2, 9), "saturates", (-2, 2), "inconclusive"),
    ],
)
def test_claim3_medium_like_bc(rise, cls, vs_bc, want):
    t = make(
        diffs={("hopper-medium", "dt", "bc"): (sum(vs_bc) / 2, *vs_bc)},
        curves={
            ("hopper-medium", "dt"): {
                "classification": cls,
                "rise": sum(rise) / 2,
                "rise_ci_low": rise[0],
                "rise_ci_high": rise[1],
            }
        },
    )
    assert verdict(t, claims._medium_like_bc) == want


# --- claim 4: context, exposure-matched ---------------------------------------------------


@pytest.mark.parametrize(
    "me, mr, want",
    [
        ((3, 10), (-2, 2), "reproduces"),
        ((-1, 2), (-2, 2), "does not reproduce"),  # no gain on medium-expert
        ((3, 10), (6, 12), "does not reproduce"),  # context matters on medium-replay too
        ((-3, 10), (-2, 2), "inconclusive"),
    ],
)
def test_claim4_context_exposure_matched(me, mr, want):
    t = make(
        diffs={
            ("hopper-medium-expert", "dt", "dt K=1 matched"): (sum(me) / 2, *me),
            ("hopper-medium-replay", "dt", "dt K=1 matched"): (sum(mr) / 2, *mr),
        }
    )
    assert verdict(t, claims._context) == want


def test_claim4_is_not_run_without_the_exposure_matched_cells():
    t = make(diffs={("hopper-medium-expert", "dt", "bc"): (5, 1, 9)})
    assert claims._context(t, "hopper") is None


# --- claim 5: DDT +10% on average -------------------------------------------------------


@pytest.mark.parametrize(
    "per_level, speed, want",
    [
        ([(5, 3, 7)] * 3, 1.5, "reproduces"),  # +10% of 50 on every level
        ([(0.5, -0.5, 1.5)] * 3, 1.5, "does not reproduce"),  # +1%: half the +10% excluded
        ([(12, 8, 16), (12, 8, 16), (-6, -10, -2)], 1.5, "does not reproduce"),  # one worse
        ([(5, 3, 7)] * 3, 0.9, "does not reproduce"),  # not cheaper
        ([(5, -10, 20)] * 3, 1.5, "inconclusive"),
    ],
)
def test_claim5_ddt_mean_over_levels(per_level, speed, want):
    diffs = {
        (f"hopper-{lv}", "ddt", "dt"): (*v, speed)
        for lv, v in zip(claims.LEVELS, per_level, strict=True)
    }
    assert verdict(make(diffs=diffs), claims._ddt) == want


def test_claim5_reads_a_comparison_row_in_either_orientation():
    """dt − ddt rows are turned into ddt − dt: signs, interval and speed flip."""
    diffs = {(f"hopper-{lv}", "dt", "ddt"): (-5, -7, -3, 1 / 1.5) for lv in claims.LEVELS}
    assert verdict(make(diffs=diffs), claims._ddt) == "reproduces"


# --- claim 6 and 10: A beats B ----------------------------------------------------------


@pytest.mark.parametrize(
    "ci, want",
    [
        ((5, 15), "reproduces"),
        ((-10, -3), "does not reproduce"),
        ((-2, 2), "does not reproduce"),  # equal within ±5: no gain
        ((-8, 10), "inconclusive"),
    ],
)
def test_claim6_dt_beats_bc(ci, want):
    t = make(diffs={("hopper-medium-replay", "dt", "bc"): (sum(ci) / 2, *ci)})
    assert verdict(t, claims._dt_beats_bc) == want


@pytest.mark.parametrize(
    "env, ci, want",
    [
        ("hopper", (2, 12), "reproduces"),
        ("hopper", (-8, 3), "does not reproduce"),  # below half of Wu et al.'s +6.7
        ("halfcheetah", (-8, 3), "inconclusive"),  # no published gain to hold it to
        ("walker2d", (-12, -6), "does not reproduce"),
    ],
)
def test_claim10_edt_beats_dt_on_medium_replay(env, ci, want):
    t = make(diffs={(f"{env}-medium-replay", "edt", "dt"): (sum(ci) / 2, *ci)})
    assert verdict(t, claims._edt, env) == want


# --- claims 7 and 8: spread across seeds -------------------------------------------------


@pytest.mark.parametrize(
    "mr, std_sin, want",
    [
        ((3, 9), 2.0, "reproduces"),
        ((3, 9), 30.0, "does not reproduce"),  # steadier is refuted: 3× the spread
        ((-9, -3), 2.0, "does not reproduce"),  # worse on medium-replay
    ],
)
def test_claim7_sinusoidal_timestep_embedding(mr, std_sin, want):
    scores = {}
    for lv in ("medium", "medium-expert"):
        scores[(f"hopper-{lv}", "dt sinusoidal")] = (50.0, std_sin, 5)
        scores[(f"hopper-{lv}", "dt")] = (50.0, 10.0, 5)
    t = make(
        diffs={("hopper-medium-replay", "dt sinusoidal", "dt"): (sum(mr) / 2, *mr)},
        scores=scores,
    )
    assert verdict(t, claims._sinusoidal) == want


@pytest.mark.parametrize(
    "std_gated, want",
    [(2.0, "reproduces"), (16.0, "does not reproduce"), (8.0, "inconclusive")],
)
def test_claim8_gated_residuals_spread(std_gated, want):
    scores = {}
    for ds in DATASETS:
        scores[(ds, "dt gated")] = (50.0, std_gated, 5)
        scores[(ds, "dt")] = (50.0, 8.0, 5)
    assert verdict(make(scores=scores), claims._gated, None) == want


def test_the_spread_rule_says_no_when_the_spreads_are_shown_equal():
    assert claims.lower(0.85, 1.2) == "does not reproduce"
    assert claims.lower(0.5, 1.2) == "inconclusive"


# --- claim 9: RvS matches DT ------------------------------------------------------------


@pytest.mark.parametrize(
    "ci, want",
    [((-2, 2), "reproduces"), ((10, 20), "does not reproduce"), ((-1, 14), "inconclusive")],
)
def test_claim9_rvs_matches_dt(ci, want):
    diffs = {(ds, "rvs", "dt"): (sum(ci) / 2, *ci) for ds in DATASETS}
    assert verdict(make(diffs=diffs), claims._rvs, None) == want


def test_a_mean_over_datasets_narrows_the_interval():
    d = {"diff": 1.0, "lo": -9.0, "hi": 11.0, "base": 50.0}
    m, lo, hi = claims.mean_of([d] * 9)
    assert m == pytest.approx(1.0) and hi - lo == pytest.approx(20.0 / 3)


# --- claims 1 and 2: seed-study-cpu's rules, on the v2 tables ------------------------------


def test_claims_1_and_2_keep_the_v1_rules():
    yes = make(
        curves={
            ("hopper-medium-replay", "dt"): {"classification": "follows", "shape": "linear"},
            ("hopper-medium-expert", "dt"): {},
        }
    )
    yes.b.loc[yes.b.dataset == "hopper-medium-replay", ["slope_ci_low", "slope_ci_high"]] = [
        0.7,
        1.1,
    ]
    assert verdict(yes, claims._follows) == "reproduces"
    assert verdict(yes, claims._half_max) == "reproduces"  # g* CI 0.42–0.58 of the top
    no = make(
        curves={
            ("hopper-medium-replay", "dt"): {"g_star_of_dataset_best": 0.5},
            ("hopper-medium-expert", "dt"): {"g_star_ci_low": 90.0, "g_star_ci_high": 110.0},
        }
    )
    assert verdict(no, claims._follows) == "does not reproduce"
    assert verdict(no, claims._half_max) == "does not reproduce"
    # the same curves from one training seed: no reading, whatever the point estimates say
    no.b["n_seeds"] = 1
    assert verdict(no, claims._follows) == "inconclusive (one seed)"
    assert verdict(no, claims._half_max) == "inconclusive (one seed)"
    yes.b["n_seeds"] = 2
    assert verdict(yes, claims._follows) == "reproduces"


# --- the script ---------------------------------------------------------------------------


def test_roles_resolve_to_one_label_or_none_and_refuse_ambiguity():
    labels = set(LABEL.values())
    for role in claims.ROLES:
        assert claims.resolve(labels, role) == LABEL[role]
    assert claims.resolve({"dt K=20"}, "edt") is None
    with pytest.raises(SystemExit, match="several"):
        claims.resolve({"rvs (a=1)", "rvs (a=2)"}, "rvs")
    # RvS reads no history: labelled without K, and with K=20 in reports written before
    assert claims.resolve({"rvs", "rvs (weights=step 3000)", "dt K=20"}, "rvs") == "rvs"
    assert claims.resolve({"rvs K=20", "rvs K=20 (weights=step 6000)"}, "rvs") == "rvs K=20"
    assert claims.parse_label("dt K=1 (match_targets=20)") == ("dt", 1, {"match_targets": "20"})


def test_claims_script_on_a_real_report(tmp_path):
    """Through `dtbench report`'s own tables: labels, columns and orientation as written.
    Missing configurations come out as "not run", never as a verdict."""
    from test_report import synthetic_sweep

    from dtbench.report import build

    curves = {
        ("medium-replay", "dt"): lambda t: min(t, 3300.0),
        ("medium-replay", "bc"): lambda t: 1000.0,
        ("medium-expert", "dt"): lambda t: min(t, 1800.0),
        ("medium", "dt"): lambda t: 1500.0,
        ("medium", "bc"): lambda t: 1500.0,
    }
    for (level, model), fn in curves.items():
        for s in range(3):
            synthetic_sweep(tmp_path / "in" / f"{level}-{model}-{s}", model, s, fn, level=level)
    r = build([tmp_path / "in"], n_boot=50, agg_reps=200)
    (tmp_path / "rep" / "tables").mkdir(parents=True)
    for name in ("scores", "boundaries", "comparisons"):  # as write_report writes them
        getattr(r, name).to_csv(tmp_path / "rep" / "tables" / f"{name}.csv", index=False)
    text = claims.main(tmp_path / "rep")
    rows = {
        line.split(" | ")[0].strip("| ").split(".")[0]: line.rsplit("**", 2)[1]
        for line in text.splitlines()
        if line.startswith("| ") and "**" in line
    }
    assert rows["6"] == "reproduces"  # DT 3300-capped vs BC at 1000 on medium-replay
    assert rows["3"] in ("reproduces", "inconclusive")  # flat DT, equal to BC
    for n in ("4", "5", "7", "8", "9", "10"):
        assert rows[n] == "–", (n, rows[n])
    assert "| hopper-medium-replay | " in text and "| 82.7 |" in text


def test_every_role_and_context_resolves_on_the_grid_studys_own_cells(tmp_path):
    """The grid's study file, as the report will label its cells: run.json configs resolved
    as the study resolves them, beside synthetic sweeps. Every role of claims.py finds its
    one cell and context.py finds K = 1, 5, 10, 20, 40, so no claim reads "not run" for a
    label the grid spells another way."""
    from test_report import synthetic_sweep

    from dtbench.fsutil import write_json
    from dtbench.report import build
    from dtbench.study.spec import cell_config, load_study

    study = load_study("seed-study-v2")
    cells = [c for c in study.cells if c.dataset == "hopper-medium-replay" and c.seed == 0]
    for c in cells:
        cfg = cell_config(study, c).to_dict()
        run = tmp_path / "runs" / c.name
        sweep = synthetic_sweep(
            run / "sweep",
            c.model,
            0,
            lambda t: 0.5 * t,
            level="medium-replay",
            context=cfg["model"]["context"],
        )
        for step in study.overrides["keep_checkpoints"]:  # as the grid sweeps them
            synthetic_sweep(
                run / f"sweep-step{step}",
                c.model,
                0,
                lambda t: 0.4 * t,
                level="medium-replay",
                context=cfg["model"]["context"],
                checkpoint=f"step {step}",
            )
        write_json(run / "run.json", {"config": cfg})
        assert sweep.parent == run
    r = build([tmp_path / "runs"], n_boot=20, agg_reps=50)
    labels = set(r.scores.label)
    kept = len(study.overrides["keep_checkpoints"])
    assert kept == 2 and len(labels) == (kept + 1) * len(cells)
    assert len(cells) == len(claims.ROLES) + 3
    found = {role: claims.resolve(labels, role) for role in claims.ROLES}
    assert None not in found.values() and len(set(found.values())) == len(found), found
    spec = importlib.util.spec_from_file_location("context_v2", PATH.with_name("context.py"))
    context = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(context)
    assert sorted(k for k in map(context.context_of, labels) if k) == [1, 5, 10, 20, 40]
