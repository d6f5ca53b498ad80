"""The ten claims of seed-study-v2, decided from a dtbench report's tables.

    python docs/results/seed-study-v2/claims.py REPORT_DIR > claims.md

Reads REPORT/tables/{scores,boundaries,comparisons}.csv (written by `dtbench report`) and
prints one Markdown table per env (claims decided on one env's levels), one for the claims
decided across every dataset, and the DT paper's D4RL scores beside ours for orientation.
Each row: the claim, the rule that decides it, the evidence with its 95% intervals, the
verdict: reproduces, does not reproduce, inconclusive (the interval allows both), or not
run (a cell the rule needs is missing). The rules are fixed in README.md before any result
and tested in tests/test_claims_v2.py on synthetic tables where each must say "does not
reproduce". Claims 1 and 2 keep seed-study-cpu's rules (the same code); the others are the
reviewed rules.

Differences are the report's paired comparisons (A − B at the DT paper's target, paired by
(target, reset seed), hierarchical bootstrap over training seeds then pairs). A mean over
several datasets combines their intervals as independent normal errors
(se = CI width / 3.92). Spread is the across-seed variance of the headline score, pooled
over datasets, compared by an F interval.
"""

from __future__ import annotations

import importlib.util
import math
import re
import sys
from pathlib import Path

import pandas as pd
from scipy import stats

from dtbench.analysis.boundary import TOLERANCE  # ±5 normalized: "no effect", one value

_V1 = Path(__file__).parents[1] / "seed-study-cpu" / "claims.py"
_spec = importlib.util.spec_from_file_location("claims_v1", _V1)
v1 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(v1)

LEVELS = ("medium", "medium-replay", "medium-expert")
Z = 1.959964

# The configurations of the grid, as the report labels them: model, K, and the settings in
# which a cell differs from the grid's usual value (docs/results/seed-study-v2/README.md).
ROLES: dict[str, tuple[str, int | None, dict[str, str]]] = {
    "dt": ("dt", 20, {}),
    "ddt": ("ddt", 20, {}),
    "ddt linear head": ("ddt", 20, {"head": "1"}),
    "dt K=1 matched": ("dt", 1, {"match_targets": "20"}),
    "bc": ("bc", 20, {}),
    "rvs": ("rvs", None, {"*": ""}),  # RvS's own settings differ from the transformers'
    "edt": ("edt", 20, {}),
    "dt sinusoidal": ("dt", 20, {"ts": "sinusoidal"}),
    "dt gated": ("dt", 20, {"res": "gated"}),
}

# DT paper (Chen et al. 2021), Table 2: D4RL normalized scores, 3 seeds. Another dataset
# (D4RL's files on gym v2), printed beside ours for orientation only.
DT_PAPER = {
    "halfcheetah-medium": 42.6,
    "halfcheetah-medium-replay": 36.6,
    "halfcheetah-medium-expert": 86.8,
    "hopper-medium": 67.6,
    "hopper-medium-replay": 82.7,
    "hopper-medium-expert": 107.6,
    "walker2d-medium": 74.0,
    "walker2d-medium-replay": 66.6,
    "walker2d-medium-expert": 108.1,
}
EDT_GAIN = {"hopper": 89.4 - 82.7}  # Wu et al. 2023, medium-replay, EDT − DT


def parse_label(label: str) -> tuple[str, int, dict[str, str]]:
    """(model, K, extras) of "dt K=20 (res=gated)"; a model that reads no history is labelled
    without K ("rvs (weights=step 3000)"; K = -1), as reports before that labelled it K=20."""
    m = re.fullmatch(r"(\S+)(?: K=(\d+))?(?: \((.*)\))?", label)
    if m is None:
        return label, -1, {}
    extras = dict(kv.split("=", 1) for kv in m.group(3).split(", ")) if m.group(3) else {}
    return m.group(1), int(m.group(2) or -1), extras


def resolve(labels, role: str) -> str | None:
    """The report's label of a role, or None when that configuration did not run. The
    claims read each run's last weights: the sweeps of its kept checkpoints (labelled
    "weights=step N") are the report's best-checkpoint table, never a role."""
    model, k, extras = ROLES[role]
    hits = []
    for label in labels:
        lm, lk, le = parse_label(label)
        if lm != model or (k is not None and lk != k) or "weights" in le:
            continue
        if "*" in extras or le == extras:
            hits.append(label)
    if len(hits) > 1:
        raise SystemExit(f"claims.py: role {role!r} matches several cells: {hits}")
    return hits[0] if hits else None


class Tables:
    """The report's tables, looked up by dataset and role."""

    def __init__(self, scores: pd.DataFrame, boundaries: pd.DataFrame, comps: pd.DataFrame):
        self.s, self.b, self.c = scores, boundaries, comps
        labels = set(scores.label) | set(boundaries.label) | set(comps.a) | set(comps.b)
        self.label = {r: resolve(labels, r) for r in ROLES}
        self.envs = sorted({d.split("-", 1)[0] for d in scores.dataset})

    def curve(self, ds: str, role: str):
        lb = self.label[role]
        return None if lb is None else v1.curve(self.b, ds, lb)

    def score(self, ds: str, role: str):
        lb = self.label[role]
        rows = self.s[(self.s.dataset == ds) & (self.s.label == lb)]
        return None if lb is None or rows.empty else rows.iloc[0]

    def diff(self, ds: str, a: str, b: str) -> dict | None:
        """A − B on one dataset (the row of either orientation, turned to A − B)."""
        la, lb = self.label[a], self.label[b]
        if la is None or lb is None:
            return None
        for x, y, sign in ((la, lb, 1), (lb, la, -1)):
            rows = self.c[(self.c.dataset == ds) & (self.c.a == x) & (self.c.b == y)]
            if rows.empty:
                continue
            r = rows.iloc[0]
            lo, hi = (r.ci_low, r.ci_high) if sign > 0 else (-r.ci_high, -r.ci_low)
            base = r.score_b if sign > 0 else r.score_a
            speed = r.train_speed_ratio
            if sign < 0 and not pd.isna(speed):
                speed = 1 / speed
            return {
                "diff": sign * r["diff"],
                "lo": lo,
                "hi": hi,
                "base": base,
                "speed": speed,
                "seeds": int(min(r.seeds_a, r.seeds_b)),
            }
        return None


def fmt(v, nd: int = 1) -> str:
    return v1.fmt(v, nd)


def ci(lo, hi, nd: int = 1) -> str:
    return v1.interval(lo, hi, nd)


def _nan(*xs) -> bool:
    return any(x is None or pd.isna(x) for x in xs)


# --- the verdict rules, one each ---------------------------------------------------------


def better(lo, hi, margin: float = TOLERANCE) -> str:
    """ "A beats B" from the interval of A − B: above 0 reproduces; below 0, or inside
    ±margin (no effect worth the name), does not; anything else is inconclusive."""
    if _nan(lo, hi):
        return "inconclusive (one seed)"
    if lo > 0:
        return "reproduces"
    if hi < 0 or (lo > -margin and hi < margin):
        return "does not reproduce"
    return "inconclusive"


def same(lo, hi, margin: float = TOLERANCE) -> str:
    """ "A matches B": the interval of A − B inside ±margin reproduces; wholly outside it
    does not; overlapping its edge is inconclusive."""
    if _nan(lo, hi):
        return "inconclusive (one seed)"
    if lo > -margin and hi < margin:
        return "reproduces"
    if lo >= margin or hi <= -margin:
        return "does not reproduce"
    return "inconclusive"


def lower(lo, hi, margin: float = 1.25) -> str:
    """ "A's spread is lower" from the interval of the ratio of std A / std B: below 1
    reproduces; above 1, or inside [1/margin, margin] (equal spreads), does not."""
    if _nan(lo, hi):
        return "inconclusive (one seed)"
    if hi < 1:
        return "reproduces"
    if lo > 1 or (lo > 1 / margin and hi < margin):
        return "does not reproduce"
    return "inconclusive"


def combine(verdicts: list[str]) -> str:
    """All parts of a claim must reproduce; any part that does not, does not."""
    if any(v.startswith("does not") for v in verdicts):
        return "does not reproduce"
    if all(v == "reproduces" for v in verdicts):
        return "reproduces"
    return next(v for v in verdicts if v != "reproduces")


def mean_of(diffs: list[dict], relative: bool = False) -> tuple[float, float, float]:
    """Mean of several datasets' differences with its interval (independent normal errors;
    relative: each difference divided by B's score)."""
    if any(_nan(d["lo"], d["hi"]) for d in diffs):
        m = sum(d["diff"] / (abs(d["base"]) if relative else 1) for d in diffs) / len(diffs)
        return m, math.nan, math.nan
    scale = [abs(d["base"]) if relative else 1.0 for d in diffs]
    m = sum(d["diff"] / s for d, s in zip(diffs, scale, strict=True)) / len(diffs)
    se = math.sqrt(
        sum(((d["hi"] - d["lo"]) / (2 * Z) / s) ** 2 for d, s in zip(diffs, scale, strict=True))
    ) / len(diffs)
    return m, m - Z * se, m + Z * se


def spread_ratio(rows_a: list, rows_b: list) -> tuple[float, float, float]:
    """std A / std B of the headline score across training seeds, variances pooled over
    datasets, with the F interval of the ratio."""

    def pooled(rows):
        dof = sum(int(r.seeds) - 1 for r in rows)
        ss = sum((int(r.seeds) - 1) * float(r.score_std) ** 2 for r in rows)
        return ss / dof if dof > 0 else math.nan, dof

    va, da = pooled(rows_a)
    vb, db = pooled(rows_b)
    if not (da > 0 and db > 0) or _nan(va, vb) or vb == 0:
        return math.nan, math.nan, math.nan
    ratio = va / vb
    lo = ratio / stats.f.ppf(0.975, da, db)
    hi = ratio / stats.f.ppf(0.025, da, db)
    return math.sqrt(ratio), math.sqrt(lo), math.sqrt(hi)


# --- the claims -------------------------------------------------------------------------
# A check gets the tables and the env (None for claims across every dataset) and returns
# (evidence, verdict), or None when a cell it needs has not run.


def _one_seed(t: Tables, ds: str, got):
    """v1's rules for claims 1 and 2 read point estimates where an interval is missing; a
    DT curve of one training seed (the report's n_seeds) is no reading: inconclusive, as
    every other rule says without intervals across seeds."""
    r = t.curve(ds, "dt")
    if got is not None and r is not None and "n_seeds" in r and r.n_seeds < 2:
        return got[0], "inconclusive (one seed)"
    return got


def _follows(t: Tables, env: str):
    got = v1._follows_on_medium_replay(t.b, t.c, env)  # reads the cell "dt K=20"
    return _one_seed(t, f"{env}-medium-replay", got)


def _half_max(t: Tables, env: str):
    return _one_seed(t, f"{env}-medium-expert", v1._boundary_at_half(t.b, t.c, env))


def _medium_like_bc(t: Tables, env: str):
    ds = f"{env}-medium"
    r, d = t.curve(ds, "dt"), t.diff(ds, "dt", "bc")
    if r is None or d is None:
        return None
    ev = (
        f"DT's rise {fmt(r.rise)} {ci(r.rise_ci_low, r.rise_ci_high)} (class "
        f"{r.classification}; the data's best − mean {fmt(r.data_spread)}); DT − BC "
        f"{fmt(d['diff'])} {ci(d['lo'], d['hi'])}"
    )
    if _nan(r.rise_ci_low, r.rise_ci_high):
        rise = "inconclusive (one seed)"
    elif r.classification == "cannot tell":
        rise = "inconclusive"  # the data's spread is inside the tolerance: no test
    elif r.rise_ci_low > -TOLERANCE and r.rise_ci_high < TOLERANCE:
        rise = "reproduces"
    elif r.rise_ci_low >= TOLERANCE or r.rise_ci_high <= -TOLERANCE:
        rise = "does not reproduce"
    else:
        rise = "inconclusive"
    return ev, combine([rise, same(d["lo"], d["hi"])])


def _context(t: Tables, env: str):
    me = t.diff(f"{env}-medium-expert", "dt", "dt K=1 matched")
    mr = t.diff(f"{env}-medium-replay", "dt", "dt K=1 matched")
    if me is None or mr is None:
        return None
    ev = (
        f"K=20 − K=1 (exposure-matched): medium-expert {fmt(me['diff'])} "
        f"{ci(me['lo'], me['hi'])}; medium-replay {fmt(mr['diff'])} {ci(mr['lo'], mr['hi'])}"
    )
    return ev, combine([better(me["lo"], me["hi"]), same(mr["lo"], mr["hi"])])


def _ddt(t: Tables, env: str):
    diffs = {lv: t.diff(f"{env}-{lv}", "ddt", "dt") for lv in LEVELS}
    if any(d is None for d in diffs.values()):
        return None
    m, lo, hi = mean_of(list(diffs.values()), relative=True)
    speeds = [d["speed"] for d in diffs.values()]
    pct = ci(100 * lo, 100 * hi, 0) + ("" if _nan(lo, hi) else "%")  # "–" alone: no interval
    ev = "; ".join(f"{lv} {fmt(d['diff'])} {ci(d['lo'], d['hi'])}" for lv, d in diffs.items()) + (
        f"; mean relative {fmt(100 * m, 0)}% {pct}; speed "
        + ", ".join(f"×{fmt(s, 2)}" for s in speeds)
    )
    if _nan(lo, hi):
        gain = "inconclusive (one seed)"
    elif hi < 0.05:  # the data exclude half the paper's +10%
        gain = "does not reproduce"
    elif lo > 0 and m >= 0.05:
        gain = "reproduces"
    else:
        gain = "inconclusive"
    worse = any(not _nan(d["hi"]) and d["hi"] < 0 for d in diffs.values())
    slower = any(not _nan(s) and s <= 1 for s in speeds)
    parts = [gain, "does not reproduce" if worse or slower else "reproduces"]
    return ev, combine(parts)


def _dt_beats_bc(t: Tables, env: str):
    d = t.diff(f"{env}-medium-replay", "dt", "bc")
    if d is None:
        return None
    return f"DT − BC {fmt(d['diff'])} {ci(d['lo'], d['hi'])}", better(d["lo"], d["hi"])


def _sinusoidal(t: Tables, env: str):
    mr = t.diff(f"{env}-medium-replay", "dt sinusoidal", "dt")
    rows = {
        r: [t.score(f"{env}-{lv}", r) for lv in ("medium", "medium-expert")]
        for r in ("dt sinusoidal", "dt")
    }
    if mr is None or any(x is None for v in rows.values() for x in v):
        return None
    s, lo, hi = spread_ratio(rows["dt sinusoidal"], rows["dt"])
    ev = (
        f"medium-replay sinusoidal − lookup {fmt(mr['diff'])} {ci(mr['lo'], mr['hi'])}; "
        f"seed std ratio on medium and medium-expert {fmt(s, 2)} {ci(lo, hi, 2)}"
    )
    return ev, combine([better(mr["lo"], mr["hi"]), lower(lo, hi)])


def _edt(t: Tables, env: str):
    d = t.diff(f"{env}-medium-replay", "edt", "dt")
    if d is None:
        return None
    ev = f"EDT − DT {fmt(d['diff'])} {ci(d['lo'], d['hi'])}"
    gain = EDT_GAIN.get(env)
    verdict = better(d["lo"], d["hi"])
    if gain is not None:
        ev += f" (Wu et al.: +{fmt(gain)} on D4RL)"
        if verdict == "inconclusive" and d["hi"] < gain / 2:
            verdict = "does not reproduce"  # the data exclude half the published gain
    return ev, verdict


def _datasets(t: Tables) -> list[str]:
    return sorted(set(t.s.dataset))


def _gated(t: Tables, env):
    pairs = [(t.score(ds, "dt gated"), t.score(ds, "dt")) for ds in _datasets(t)]
    pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
    if not pairs:
        return None
    s, lo, hi = spread_ratio([a for a, _ in pairs], [b for _, b in pairs])
    ev = f"seed std ratio gated / plain over {len(pairs)} datasets {fmt(s, 2)} {ci(lo, hi, 2)}"
    return ev, lower(lo, hi)


def _rvs(t: Tables, env):
    diffs = [t.diff(ds, "rvs", "dt") for ds in _datasets(t)]
    diffs = [d for d in diffs if d is not None]
    if not diffs:
        return None
    m, lo, hi = mean_of(diffs)
    ev = f"RvS − DT, mean over {len(diffs)} datasets {fmt(m)} {ci(lo, hi)}"
    return ev, same(lo, hi)


PER_ENV = [
    (
        "1. medium-replay: achieved follows the target",
        "(seed-study-cpu's rule) DT follows (slope CI above 0.5), or rises with slope ≥ 0.5 "
        "to a plateau at ≥ 0.8 of the dataset's best return",
        _follows,
    ),
    (
        "2. medium-expert: boundary near half the max target",
        "(seed-study-cpu's rule) DT saturates, g*'s CI inside 0.35–0.65 of the highest target",
        _half_max,
    ),
    (
        "3. medium: barely reacts to the target, like BC",
        f"DT's rise over the targets inside ±{TOLERANCE:g} (CI) and DT − BC inside "
        f"±{TOLERANCE:g} (CI); either CI wholly outside ±{TOLERANCE:g}: does not; a dataset "
        "too narrow to tell: inconclusive",
        _medium_like_bc,
    ),
    (
        "4. context matters on medium-expert, not on medium-replay",
        "exposure-matched K=20 − K=1: CI above 0 on medium-expert (inside "
        f"±{TOLERANCE:g} or below 0: does not) and inside ±{TOLERANCE:g} on medium-replay",
        _context,
    ),
    (
        "5. DDT about +10% over DT (mean over levels), not worse on any level, cheaper",
        "mean of (DDT − DT) / DT over the three levels: CI above 0 with the estimate ≥ +5% "
        "reproduces, CI below +5% does not; no level's CI below 0; DDT trains faster",
        _ddt,
    ),
    ("6. DT beats BC on medium-replay", "DT − BC: CI above 0", _dt_beats_bc),
    (
        "7. learnable sinusoidal timestep embedding: better on medium-replay, steadier on "
        "medium and medium-expert",
        "sinusoidal − lookup on medium-replay: CI above 0; std across seeds (sinusoidal / "
        "lookup, pooled over medium and medium-expert): F interval below 1",
        _sinusoidal,
    ),
    (
        "10. Elastic DT beats DT on medium-replay",
        "EDT − DT: CI above 0; below 0, inside ±5, or (hopper) below half of Wu et al.'s "
        "+6.7: does not",
        _edt,
    ),
]

ACROSS = [
    (
        "8. gated residuals lower the run-to-run spread",
        "std across seeds (gated / plain DT, pooled over every dataset): F interval below 1; "
        "above 1 or inside [0.8, 1.25]: does not",
        _gated,
    ),
    (
        "9. RvS matches DT on these tasks",
        f"mean over datasets of RvS − DT inside ±{TOLERANCE:g} (CI); wholly outside: does not",
        _rvs,
    ),
]


def decide(t: Tables) -> dict[str, list[tuple[str, str, str, str]]]:
    """{env or "all datasets": [(claim, rule, evidence, verdict)]}."""
    out = {}
    for env in t.envs:
        out[env] = []
        for title, rule, check in PER_ENV:
            got = check(t, env)
            out[env].append((title, rule, *(got if got is not None else ("not run", "–"))))
    out["all datasets"] = []
    for title, rule, check in ACROSS:
        got = check(t, None)
        out["all datasets"].append((title, rule, *(got if got is not None else ("not run", "–"))))
    return out


def orientation(t: Tables) -> list[str]:
    lines = [
        "| dataset | DT here (ours, d4rl-match data) | DT paper on D4RL (another dataset) |",
        "|---|---|---|",
    ]
    for ds in _datasets(t):
        r = t.score(ds, "dt")
        ours = "–" if r is None else f"{fmt(r.score_mean)} {ci(r.score_ci_low, r.score_ci_high)}"
        lines.append(f"| {ds} | {ours} | {fmt(DT_PAPER.get(ds))} |")
    return lines


def main(report: Path) -> str:
    tables = report / "tables"
    t = Tables(
        pd.read_csv(tables / "scores.csv"),
        pd.read_csv(tables / "boundaries.csv"),
        pd.read_csv(tables / "comparisons.csv"),
    )
    lines = []
    for scope, rows in decide(t).items():
        lines += [
            f"### {scope}",
            "",
            "| claim | rule | evidence (95% intervals) | verdict |",
            "|---|---|---|---|",
        ]
        lines += [f"| {a} | {r} | {e} | **{v}** |" for a, r, e, v in rows]
        lines.append("")
    lines += ["### DT beside the DT paper (orientation only)", "", *orientation(t), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: claims.py REPORT_DIR")
    if not (Path(sys.argv[1]) / "tables" / "comparisons.csv").is_file():
        print(f"claims.py: {sys.argv[1]} is not a dtbench report (no tables/)", file=sys.stderr)
        sys.exit(2)
    print(main(Path(sys.argv[1])))
