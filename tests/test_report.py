import html.parser
import json
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest

from dtbench.envs import get_env
from dtbench.errors import UserError
from dtbench.evaluate.sweepdir import Sweep, summarize, write_sweep
from dtbench.report import build, write_report

HOPPER = get_env("hopper")


def synthetic_sweep(
    out,
    model,
    train_seed,
    fn,
    level="medium-expert",
    noise=30.0,
    context=20,
    checkpoint="final",
    noise_seed=None,
):
    """A sweep directory whose achieved returns follow fn(target) (raw units)."""
    rng = np.random.default_rng(train_seed if noise_seed is None else noise_seed)
    targets = np.linspace(0, 3600, 10)
    ep_t = np.repeat(targets, 5)
    rets = np.array([fn(t) for t in ep_t]) + rng.normal(0, noise, len(ep_t))
    lengths = np.full(len(ep_t), 1000)
    term = np.zeros(len(ep_t), bool)
    table = summarize(targets, ep_t, rets, lengths, term, HOPPER, 3300.0, 1500.0)
    eps = pd.DataFrame(
        {
            "target": ep_t,
            "episode": np.tile(np.arange(5), 10),
            "seed": np.tile(np.arange(5), 10),
            "return": rets,
            "normalized": HOPPER.normalize(rets),
            "length": lengths,
            "terminated": term,
        }
    )
    protocol = {
        "run": str(out),
        "model": model,
        "context": context,
        "timestep_embedding": "lookup",
        "residual": "plain",
        "train_seed": train_seed,
        "train_steps": 100,
        "checkpoint": checkpoint,
        "env_id": "Hopper-v5",
        "dataset_level": level,
        "dataset_fingerprint": f"sha256:{level}",
        "dataset_best_return": 3300.0,
        "dataset_mean_return": 1500.0,
        "targets": [float(t) for t in targets],
        "episodes_per_target": 5,
        "precision": "fp32",
        "env_steps_per_s": 1000.0,
        "ref_min": HOPPER.ref_min,
        "ref_max": HOPPER.ref_max,
        "ref_source": "D4RL",
        "reset_seeds": "0..4",
        "device": "cpu",
        "ci": "bootstrap",
    }
    write_sweep(Sweep(protocol, table, eps), out)
    return out


def test_report_finds_boundaries_and_writes_every_artifact(tmp_path):
    for s in range(3):
        synthetic_sweep(tmp_path / "in" / f"dt-{s}", "dt", s, lambda t: min(t, 1800.0))
        synthetic_sweep(tmp_path / "in" / f"bc-{s}", "bc", s, lambda t: 1200.0)
        synthetic_sweep(
            tmp_path / "in" / f"ddt-{s}", "ddt", s, lambda t: 0.9 * t, level="medium-replay"
        )
    r = build([tmp_path / "in"], n_boot=50)
    b = r.boundaries.set_index("label")
    me = r.boundaries[r.boundaries.dataset == "hopper-medium-expert"].set_index("label")
    assert me.loc["dt K=20", "classification"] == "saturates"
    g = me.loc["dt K=20", "g_star_raw"]
    assert abs(g - 1800) < 150
    assert me.loc["bc K=20", "classification"] == "ignores"
    assert b.loc["ddt K=20", "classification"] == "follows"
    s = r.scores.set_index("label")
    assert s.loc["dt K=20", "seeds"] == 3 and s.loc["dt K=20", "score_target_raw"] == 3600.0
    assert s.loc["dt K=20", "score_at"] == "paper" and s.loc["dt K=20", "at_paper_low"] is None
    assert np.isfinite(s.loc["dt K=20", "score_ci_low"])
    # comparisons: only models on the same dataset, the newer/longer-context one as A
    cmp = r.comparisons
    assert len(cmp) == 1
    row = cmp.iloc[0]
    assert (row.dataset, row.a, row.b) == ("hopper-medium-expert", "dt K=20", "bc K=20")
    truth = float(HOPPER.normalize(np.array([1800.0]))[0] - HOPPER.normalize(np.array([1200.0]))[0])
    assert abs(row["diff"] - truth) < 3 and row.ci_low < truth < row.ci_high
    assert row.paired and row.pairs == 5 and (row.seeds_a, row.seeds_b) == (3, 3)
    assert "paired by (target, reset seed)" in row.method
    xa = s.loc["dt K=20"]
    assert row.score_a == pytest.approx(xa.score_mean)
    # dt's unconditioned twin is bc (same network): dt − bc at each of the 10 targets
    tw = r.twins
    assert len(tw) == 10 and set(tw.label) == {"dt K=20"} and set(tw.twin) == {"bc K=20"}
    low = tw.iloc[0]  # target 0: dt follows to ~0, bc plays its 1,200 anyway
    assert low["diff"] < -20 and low.ci_high < 0
    assert row.relative_diff == pytest.approx(row["diff"] / row.score_b)
    out = write_report(r, tmp_path / "rep")
    for f in (
        "tables/comparisons.csv",
        "report.md",
        "report.html",
        "tables/scores.csv",
        "tables/ablations.csv",
        "tables/boundaries.csv",
        "tables/cost.csv",
        "tables/twins.csv",
        "tables/aggregates.csv",
        "tables/improvement.csv",
        "figures/response.png",
        "figures/response.svg",
    ):
        assert (out / f).is_file(), f
    md = (out / "report.md").read_text()
    assert "## Protocol" in md and "saturates" in md and "111.2" in md
    assert "*Empty: fewer than two datasets that every model has.*" in md
    assert "nan" not in md.lower().replace("nanmean", "")


class _Tags(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.srcs, self.links, self.open = [], [], []

    def handle_starttag(self, tag, attrs):
        d = dict(attrs)
        if "src" in d:
            self.srcs.append(d["src"])
        if tag == "link" or ("href" in d and tag != "a"):
            self.links.append(d)


def test_html_is_self_contained(tmp_path):
    synthetic_sweep(tmp_path / "in" / "dt-0", "dt", 0, lambda t: min(t, 1800.0))
    out = write_report(build([tmp_path / "in"], n_boot=20), tmp_path / "rep")
    text = (out / "report.html").read_text()
    p = _Tags()
    p.feed(text)
    assert p.srcs and all(s.startswith("data:image/png;base64,") for s in p.srcs)
    assert not p.links
    assert "http://" not in text and "https://" not in text


def test_report_cli_on_smoke_runs(cli, smoke_runs, tmp_path):
    for model in ("dt", "ddt", "rvs"):
        r = cli(
            "sweep-rtg",
            smoke_runs[model],
            "--episodes",
            2,
            "--targets",
            "0:120:4",
            "--max-steps",
            30,
            "--out",
            tmp_path / "sweeps" / model,
        )
        assert r.code == 0, r.err
    assert "rvs on Hopper" in " ".join(r.out.split())  # RvS reads no history: no K
    r = cli(
        "report",
        tmp_path / "sweeps" / "dt",
        tmp_path / "sweeps" / "ddt",
        tmp_path / "sweeps" / "rvs",
        smoke_runs["bc"],
        "--out",
        tmp_path / "rep",
        "--bootstrap",
        20,
    )
    assert r.code == 0, r.err
    assert "skipped" in r.err and "no sweep" in r.err
    assert (tmp_path / "rep" / "figures" / "loss.png").is_file()  # runs found via the protocol
    cost = pd.read_csv(tmp_path / "rep" / "tables" / "cost.csv")
    assert cost["parameters"].notna().all()
    labels = set(pd.read_csv(tmp_path / "rep" / "tables" / "scores.csv").label)
    assert labels == {"dt K=5", "ddt K=5", "rvs"}, labels
    r = cli("report", tmp_path / "sweeps" / "dt", "--out", tmp_path / "rep")
    assert r.code == 2 and "--force" in r.err
    # a folder of links to sweeps (and a link back to itself) is read like the sweeps
    linked = tmp_path / "linked"
    linked.mkdir()
    for model in ("dt", "ddt", "rvs"):
        (linked / model).symlink_to(tmp_path / "sweeps" / model, target_is_directory=True)
    (linked / "loop").symlink_to(linked, target_is_directory=True)
    r = cli("report", linked, "--out", tmp_path / "rep-linked", "--bootstrap", 20)
    assert r.code == 0, r.err
    linked_labels = set(pd.read_csv(tmp_path / "rep-linked" / "tables" / "scores.csv").label)
    assert linked_labels == labels, linked_labels
    # a quoted glob pattern is expanded by the report, and recorded as given
    r = cli(
        "report", str(tmp_path / "sweeps" / "*"), "--out", tmp_path / "rep-glob", "--bootstrap", 20
    )
    assert r.code == 0, r.err
    glob_labels = set(pd.read_csv(tmp_path / "rep-glob" / "tables" / "scores.csv").label)
    assert glob_labels == labels, glob_labels
    assert "sweeps/*" in (tmp_path / "rep-glob" / "report.md").read_text()


def test_report_errors(cli, tmp_path, smoke_runs):
    (tmp_path / "empty").mkdir()
    for args, message in [
        (["report", tmp_path / "missing"], "does not exist"),
        (["report", tmp_path / "missing-*", "--out", tmp_path / "r0"], "matches nothing"),
        (["report", tmp_path / "empty", "--out", tmp_path / "r1"], "holds no runs or sweeps"),
        (["report", smoke_runs["bc"], "--out", tmp_path / "r2"], "no sweeps to report"),
    ]:
        r = cli(*args)
        assert r.code == 2 and message in r.err, (args, r.err)
    assert not (tmp_path / "r1").exists()


def test_mismatched_targets_are_skipped(tmp_path):
    synthetic_sweep(tmp_path / "in" / "a", "dt", 0, lambda t: t)
    b = synthetic_sweep(tmp_path / "in" / "b", "dt", 1, lambda t: t)
    doc = json.loads((b / "sweep.json").read_text())
    doc["protocol"]["targets"] = doc["protocol"]["targets"][::-1]
    (b / "sweep.json").write_text(json.dumps(doc))
    r = build([tmp_path / "in"], n_boot=10)
    assert len(r.curves) == 1 and len(r.curves[0].items) == 1
    assert any("targets or episodes differ" in why for _, why in r.skipped)


def test_unknown_input_kind(tmp_path):
    f = tmp_path / "x.txt"
    f.write_text("x")
    with pytest.raises(UserError, match="neither a run"):
        build([f])


@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs Debian's chromium")
def test_html_renders_in_headless_chromium(tmp_path):
    for s in range(2):
        synthetic_sweep(tmp_path / "in" / f"dt-{s}", "dt", s, lambda t: min(t, 1800.0))
    out = write_report(build([tmp_path / "in"], n_boot=20), tmp_path / "rep")
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            "chromium",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=1200,1800",
            f"--screenshot={shot}",
            (out / "report.html").as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=False,
    )
    assert shot.is_file() and shot.stat().st_size > 50_000  # a page with tables and figures


@pytest.mark.parametrize("seeds", [3, 1])
def test_seed_study_claims_script_reads_the_report(tmp_path, seeds):
    """docs/results/seed-study-cpu/claims.py on curves whose verdicts are known. With one
    seed, a claim decided by an interval across seeds is inconclusive, never a verdict."""
    claims = _results_script("claims")

    # dataset best 3300 raw = 102 normalized; hinge plateau there for medium-replay
    curves = {
        ("medium-replay", "dt", 20): lambda t: min(t, 3300.0),
        ("medium-replay", "dt", 1): lambda t: min(t, 3300.0),
        ("medium-replay", "bc", 20): lambda t: 1000.0,
        ("medium-expert", "dt", 20): lambda t: min(t, 1800.0),  # half the 3600 maximum
        ("medium-expert", "dt", 1): lambda t: 900.0,
        ("medium-expert", "ddt", 20): lambda t: min(t, 1800.0) - 300.0,  # clearly worse
        ("medium", "dt", 20): lambda t: 1500.0,
    }
    for (level, model, k), fn in curves.items():
        for s in range(seeds):
            synthetic_sweep(
                tmp_path / "in" / f"{level}-{model}{k}-{s}", model, s, fn, level=level, context=k
            )
    write_report(build([tmp_path / "in"], n_boot=50), tmp_path / "rep")
    table = claims.main(tmp_path / "rep")
    verdicts = {
        line.split(" | ")[0].strip("| ")[:2]: line.rsplit("**", 2)[1]
        for line in table.splitlines()
        if line.startswith("| ") and "**" in line
    }
    one = "inconclusive (one seed)"
    assert verdicts == {
        "1.": "reproduces",
        "2.": "reproduces",
        "3.": "reproduces",
        "4.": "reproduces" if seeds > 1 else one,
        "5.": "does not reproduce" if seeds > 1 else one,
        "6.": "reproduces" if seeds > 1 else one,
    }, table


def test_seed_study_modes_script_splits_episodes_between_the_two_behaviours(tmp_path):
    """docs/results/seed-study-cpu/modes.py on a model that plays medium below a target of
    1,800 and expert above it, in every episode, and one that mixes them half and half."""
    modes = _results_script("modes")

    def switch(t):
        return 3000.0 if t > 1800 else 1000.0

    calls = iter(range(10**6))

    def mixed(t):  # alternate episodes: expert, medium, expert, ...
        return 3000.0 if next(calls) % 2 == 0 else 1000.0

    for s in range(2):
        synthetic_sweep(tmp_path / "in" / f"switch-{s}", "dt", s, switch)
        synthetic_sweep(tmp_path / "in" / f"mixed-{s}", "ddt", s, mixed)
    synthetic_sweep(tmp_path / "in" / "other", "bc", 0, switch, level="medium")  # not counted
    df = modes.modes([tmp_path / "in"])
    assert set(df.model) == {"dt K=20", "ddt K=20"}
    assert df.split.iloc[0] == pytest.approx(modes.split_point("hopper"))
    assert 30 < df.split.iloc[0] < 90
    dt = df[df.model == "dt K=20"].set_index("target")
    low, high = dt[dt.index < 50], dt[dt.index > 60]
    assert (low.expert_share == 0).all() and (high.expert_share == 1).all()
    assert (dt.seeds == 2).all() and (dt.episodes == 10).all()
    assert high.expert_side_mean.iloc[0] == pytest.approx(HOPPER.normalize(3000.0), abs=3)
    ddt = df[df.model == "ddt K=20"]
    assert ddt.expert_share.mean() == pytest.approx(0.5)  # 5 episodes a target: 3:2 or 2:3
    assert ddt.expert_share.between(0.4, 0.6).all()
    table = modes.markdown(df)
    assert (
        "| 60% (9" in table
        and "| 0% (– / 3" in table
        and f"split at {df.split.iloc[0]:.1f}" in table
    )


def _results_script(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "docs" / "results" / "seed-study-cpu" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_seed_study_rtg_response_probe_moves_with_the_return_only_where_the_model_reads_it(
    smoke_runs, tmp_path
):
    """docs/results/seed-study-cpu/rtg_response.py: BC's actions never move with the
    target, DT's and DDT's do; a DDT whose adaLN weight on the return is made large
    moves further at every target and pushes more actions to the tanh bound."""
    from safetensors.torch import load_file, save_file

    probe = _results_script("rtg_response")
    targets = (0, 40, 80, 120)
    got = {m: probe.response(smoke_runs[m], targets, windows=64) for m in ("dt", "ddt", "bc")}
    assert (got["bc"].delta_a == 0).all() and got["bc"].gamma_dev.isna().all()
    for m in ("dt", "ddt"):
        assert got[m].delta_a.iloc[0] == 0 and (got[m].delta_a.iloc[1:] > 0).all()
    assert got["ddt"].gamma_dev.notna().all()

    loud = tmp_path / "ddt-loud"
    shutil.copytree(smoke_runs["ddt"], loud)
    w = load_file(loud / "model.safetensors")
    w["norm.to_scale_shift.weight"] = w["norm.to_scale_shift.weight"] * 50 + 100.0
    save_file(w, loud / "model.safetensors")
    big = probe.response(loud, targets, windows=64)
    assert big.delta_a.is_monotonic_increasing
    assert (big.delta_a.iloc[1:].to_numpy() > got["ddt"].delta_a.iloc[1:].to_numpy()).all()
    assert big.saturated.iloc[-1] > big.saturated.iloc[0]
    assert big.gamma_dev.iloc[-1] > got["ddt"].gamma_dev.iloc[-1]

    table = probe.markdown(pd.concat(got.values()), "hopper-random", best=12.3)
    assert "| 120 | Δa" in table and "\\|γ−1\\|" in table and "best episode is 12.3" in table
    (loud / "sweep").mkdir()  # only swept runs count, as in the report
    (loud / "sweep" / "sweep.json").write_text("{}")
    shutil.copytree(smoke_runs["dt"], tmp_path / "dt-unswept")
    assert probe.runs_on(tmp_path, "hopper-random") == [loud]
    assert probe.runs_on(tmp_path, "hopper-medium") == []


def test_cells_are_whole_configs_and_labels_say_what_differs(cli, hopper_random, tmp_path):
    """A width-64 bc and a %BC (top 10%) bc are cells of their own beside plain bc, each
    labelled by what differs; the headline can be moved with --score-at."""
    runs = tmp_path / "runs"
    for name, extra in (("plain", []), ("wide", ["--width", 64]), ("top", ["--top-percent", 10])):
        r = cli(
            "train",
            hopper_random,
            "--model",
            "bc",
            "--preset",
            "smoke",
            "--steps",
            4,
            "--out",
            runs / name,
            *extra,
        )
        assert r.code == 0, r.err
        r = cli(
            "sweep-rtg", runs / name, "--targets", "0:120:5", "--episodes", 3, "--max-steps", 10
        )
        assert r.code == 0, r.err
    r = cli("report", runs, "--out", tmp_path / "rep", "--bootstrap", 20)
    assert r.code == 0, r.err
    scores = pd.read_csv(tmp_path / "rep" / "tables" / "scores.csv")
    assert sorted(scores.label) == ["bc K=5", "bc K=5 (top%=10)", "bc K=5 (width=64)"]
    assert (scores.seeds == 1).all()
    html_text = (tmp_path / "rep" / "report.html").read_text()
    assert "<div class='scroll'>" in html_text and ">nan<" not in html_text
    assert "Empty: no bc run with the same network" in html_text
    r = cli("report", runs, "--out", tmp_path / "rep2", "--score-at", "60")
    assert r.code == 0, r.err
    assert set(pd.read_csv(tmp_path / "rep2" / "tables" / "scores.csv").score_target) == {60.0}
    r = cli("report", runs, "--out", tmp_path / "rep3", "--score-at", "55")
    assert r.code == 2 and "not swept" in r.err and "0.0, 30.0, 60.0, 90.0, 120.0" in r.err
    r = cli("report", runs, "--out", tmp_path / "rep3", "--score-at", "paper")
    assert r.code == 2 and "not swept" in r.err
    assert not (tmp_path / "rep3").exists()


def test_aggregates_across_datasets_with_rliable(tmp_path):
    for level in ("medium", "medium-replay", "medium-expert"):
        for s in range(3):
            synthetic_sweep(
                tmp_path / "in" / f"{level}-dt-{s}", "dt", s, lambda t: min(t, 2000), level=level
            )
            synthetic_sweep(
                tmp_path / "in" / f"{level}-bc-{s}", "bc", s, lambda t: 900.0, level=level
            )
    r = build([tmp_path / "in"], n_boot=20, agg_reps=500)
    agg = r.aggregates.set_index(["model", "metric"])
    assert (agg["tasks"] == 3).all() and (agg["runs_per_task"] == 3).all()
    dt_iqm = agg.loc[("dt K=20", "IQM")]
    assert dt_iqm.ci_low <= dt_iqm.value <= dt_iqm.ci_high
    assert agg.loc[("dt K=20", "mean"), "value"] > agg.loc[("bc K=20", "mean"), "value"]
    imp = r.improvement.set_index(["a", "b"])
    assert imp.loc[("dt K=20", "bc K=20"), "p_improvement"] == pytest.approx(1.0)
    out = write_report(r, tmp_path / "rep")
    assert (out / "figures" / "profiles.png").is_file()
    assert "Aggregates across datasets" in (out / "report.md").read_text()


def test_aggregates_leave_out_a_model_on_few_datasets_rather_than_the_datasets(tmp_path):
    # DT and BC on three datasets, an ablation (DT K=5) on one: the aggregates keep the three
    # datasets and leave the ablation out. Were it on all but one dataset and the others on
    # only that one, the one dataset with every model would be kept instead.
    levels = ("medium", "medium-replay", "medium-expert")
    for level in levels:
        for s in range(2):
            for model in ("dt", "bc"):
                fn = (lambda t: min(t, 2000)) if model == "dt" else (lambda t: 900.0)
                synthetic_sweep(tmp_path / "in" / f"{level}-{model}-{s}", model, s, fn, level=level)
    for s in range(2):
        synthetic_sweep(
            tmp_path / "in" / f"k5-{s}", "dt", s, lambda t: 1000.0, level="medium", context=5
        )
    r = build([tmp_path / "in"], n_boot=20, agg_reps=200)
    agg = r.aggregates.set_index(["model", "metric"])
    assert set(agg.index.get_level_values("model")) == {"dt K=20", "bc K=20"}
    assert (agg["tasks"] == 3).all()
    protocol = " ".join(r.protocol)
    assert "models on fewer datasets left out: dt K=5" in protocol
    assert "datasets without" not in protocol

    from dtbench.report.tables import aggregate_inputs

    # the opposite case: three labels on medium, one of them also on medium-replay
    keep = [
        c
        for c in r.curves
        if c.dataset == "hopper-medium"
        or (c.dataset == "hopper-medium-replay" and c.label == "dt K=20")
    ]
    scores, common, notes = aggregate_inputs(keep, None)
    assert common == ["hopper-medium"] and set(scores) == {"dt K=20", "bc K=20", "dt K=5"}
    assert any("datasets without every aggregated model left out" in n for n in notes)


def test_best_checkpoint_is_reported_apart_and_its_held_out_gain_can_be_zero(tmp_path):
    """Kept checkpoints that differ only by noise: the optimistic best beats the final
    weights (the maximum of noisy scores) while the held-out gain stays near 0; a checkpoint
    truly better than the final weights shows a held-out gain that says so."""
    rows = {}
    for case, lift in (("noise", 0.0), ("real", 800.0)):
        root = tmp_path / case
        for seed in range(4):
            run = root / f"run{seed}"
            for k, step in enumerate((20, 40, 60, 80, None)):
                sweep = synthetic_sweep(
                    run / ("sweep" if step is None else f"sweep-step{step}"),
                    "dt",
                    seed,
                    lambda t, s=step, up=lift: 1500.0 + (up if s == 60 else 0.0),
                    noise=150.0,
                    checkpoint="final" if step is None else f"step {step}",
                    noise_seed=10 * seed + k,
                )
                d = json.loads((sweep / "sweep.json").read_text())
                d["protocol"]["run"] = str(run)  # the kept steps are sweeps of one run
                (sweep / "sweep.json").write_text(json.dumps(d))
        r = build([root], n_boot=20)
        assert len(r.checkpoints) == 1
        rows[case] = r.checkpoints.iloc[0]
        # the other tables keep the final weights and each kept step as cells of their own
        assert {"dt K=20", "dt K=20 (weights=step 20)", "dt K=20 (weights=step 60)"} <= set(
            r.scores["label"]
        )
    noise, real = rows["noise"], rows["real"]
    assert noise["label"] == "dt K=20" and noise["seeds"] == 4
    assert noise["checkpoints"] == "20, 40, 60, 80, 100"
    assert noise["best_mean"] > noise["final_mean"]  # optimistic by construction
    assert noise["held_out_ci_low"] <= 0 <= noise["held_out_ci_high"]  # no real gain
    assert real["best_steps"] == "60, 60, 60, 60"
    assert real["held_out_ci_low"] > 0  # 800 raw ≈ 25 normalized, found on held-out episodes
    out = write_report(build([tmp_path / "real"], n_boot=20), tmp_path / "rep")
    assert "## Best checkpoint" in (out / "report.md").read_text()
    assert (out / "tables" / "checkpoints.csv").is_file()
    # the runs given one by one, as run directories, bring their kept checkpoints too
    runs = sorted((tmp_path / "real").iterdir())
    for run in runs:
        (run / "run.json").write_text(json.dumps({"parameters": 1000}))
    by_run, by_folder = build(runs, n_boot=20), build([tmp_path / "real"], n_boot=20)
    assert set(by_run.scores["label"]) == set(by_folder.scores["label"])
    assert len(by_run.checkpoints) == 1
    assert by_run.checkpoints.iloc[0]["checkpoints"] == "20, 40, 60, 80, 100"


def test_no_kept_checkpoints_leaves_the_best_checkpoint_table_empty(tmp_path):
    for seed in range(2):
        synthetic_sweep(tmp_path / f"s{seed}", "dt", seed, lambda t: 1500.0)
    r = build([tmp_path], n_boot=20)
    assert r.checkpoints.empty


def test_protocol_names_the_precision_of_each_env_and_cells_that_mix_two(tmp_path):
    """Envs made on two kinds of machine are named with their precision; a cell whose seeds
    ran at two precisions is named, since the report pools them all the same."""
    from types import SimpleNamespace

    from dtbench.report import _precision_line
    from dtbench.report.cells import Curve
    from dtbench.report.inputs import Item

    def item(env_id, precision):
        sweep = SimpleNamespace(protocol={"env_id": env_id, "precision": precision})
        return Item(sweep, None, None, "x")

    def curve(env_id, *precs, level="medium"):
        c = Curve([item(env_id, p) for p in precs], {"model": "dt"}, "dt K=20")
        c.items[0].p["dataset_level"] = level
        return c

    one = [curve("Hopper-v5", "bf16 weights"), curve("Walker2d-v5", "bf16 weights")]
    assert _precision_line(one, ["bf16 weights"]) == "Precision at evaluation: bf16 weights."
    two = [curve("Hopper-v5", "bf16 weights"), curve("Walker2d-v5", "fp32")]
    line = _precision_line(two, ["bf16 weights", "fp32"])
    assert "(hopper: bf16 weights; walker2d: fp32)" in line and "pooled" not in line
    mixed = [curve("Hopper-v5", "bf16 weights", "fp32"), curve("Walker2d-v5", "fp32")]
    line = _precision_line(mixed, ["bf16 weights", "fp32"])
    assert "hopper:" not in line
    assert "more than one precision, pooled: hopper-medium dt K=20" in line
    assert "walker2d-medium" not in line
    assert "emulated" not in line
    # bf16 sweeps on emulated matmuls (a CPU without bf16 hardware) are counted and placed
    emu = [curve("Hopper-v5", "bf16 weights", "bf16 weights", level="medium-replay")]
    emu[0].items[1].p["bf16_kernels"] = "emulated"
    line = _precision_line(emu, ["bf16 weights"])
    want = "; 1 of the bf16 sweeps on emulated bf16 matmuls (a CPU without bf16 hardware: "
    assert want + "hopper-medium-replay)" in line and "pooled" not in line


def test_context_figure_draws_only_the_datasets_whose_cells_vary_k(tmp_path):
    """A family is the cells that differ in K only; an exposure-matched family takes the plain
    cell of its K as that K's point; kept checkpoints with a final twin are left out."""
    import warnings
    from types import SimpleNamespace

    from dtbench.report.plots import _context_families, context_figure

    def cell(ds, model, k, label, **config):
        config = {"model": model, "context": k, "match_targets": 0, **config}
        return SimpleNamespace(dataset=ds, config=config, label=label)

    mr, wm = "hopper-medium-replay", "walker2d-medium"
    dt20 = cell(mr, "dt", 20, "dt K=20")
    curves = [
        cell(mr, "dt", 5, "dt K=5"),
        dt20,
        cell(mr, "dt", 5, "dt K=5 (weights=step 3000)", weights="step 3000"),
        cell(mr, "dt", 20, "dt K=20 (weights=step 3000)", weights="step 3000"),
        cell(mr, "dt", 1, "dt K=1 (match_targets=20)", match_targets=20),
        cell(mr, "dt", 40, "dt K=40 (match_targets=20)", match_targets=20),
        cell(mr, "dt", 20, "dt K=20 (res=gated)", residual="gated"),  # not the matched K=20
        cell(wm, "dt", 20, "dt K=20"),
        cell(wm, "bc", 20, "bc K=20"),
    ]
    fams = [
        sorted((c.config["context"], c.label) for c in v)
        for v in _context_families(curves).values()
        if len(v) >= 2
    ]
    assert sorted(fams) == [
        [(1, "dt K=1 (match_targets=20)"), (20, "dt K=20"), (40, "dt K=40 (match_targets=20)")],
        [(5, "dt K=5"), (20, "dt K=20")],
    ]
    scores = pd.DataFrame(
        [
            {
                "dataset": c.dataset,
                "label": c.label,
                "family": c.label.replace(f" K={c.config['context']}", ""),
                "context": c.config["context"],
                "score_mean": 50.0 + c.config["context"],
                "score_std": 1.0,
            }
            for c in curves
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an axis without a curve warns at its legend
        paths = context_figure(curves, scores, tmp_path)
    assert paths and all(p.is_file() for p in paths)
    one_k = [c for c in curves if c.dataset == wm]  # K differs between models only
    assert context_figure(one_k, scores, tmp_path / "none") == []


def test_figures_leave_out_kept_checkpoints_that_have_their_final_curve():
    """A study keeping checkpoints has three curves a cell; the figures draw the final one
    (the checkpoints table has the others), and a checkpoint curve without it stays."""
    from types import SimpleNamespace

    from dtbench.report.plots import final_only

    def curve(ds, **config):
        return SimpleNamespace(dataset=ds, config={"model": "dt", "context": 20, **config})

    a = curve("hopper-medium")
    a3k = curve("hopper-medium", weights="step 3000")
    b3k = curve("hopper-medium", weights="step 3000", residual="gated")  # no final twin
    other = curve("walker2d-medium", weights="step 3000")  # another dataset's final is no twin
    w = curve("walker2d-medium")
    assert final_only([a, a3k, b3k, w]) == [a, b3k, w]
    assert final_only([a, other]) == [a, other]
