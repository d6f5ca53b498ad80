"""The six seed-paper claims, checked against a dtbench report's tables.

    python docs/results/seed-study-cpu/claims.py docs/results/seed-study-cpu/report > claims.md

Reads REPORT/tables/{boundaries,comparisons}.csv (written by `dtbench report`) and prints,
per env, one Markdown table: each claim, the rule that decides it (fixed here before the
study ran, the same for every model and env), the evidence with its 95% intervals, and the
verdict: reproduces, does not reproduce, or inconclusive (the interval allows both).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

MAIN = "dt K=20"  # the DT of the seed papers


def fmt(v: float, nd: int = 2) -> str:
    return "–" if pd.isna(v) else f"{v:.{nd}f}"


def interval(lo: float, hi: float, nd: int = 2) -> str:
    return "–" if pd.isna(lo) else f"[{fmt(lo, nd)}, {fmt(hi, nd)}]"


def curve(b: pd.DataFrame, ds: str, label: str = MAIN):
    rows = b[(b.dataset == ds) & (b.label == label)]
    return None if rows.empty else rows.iloc[0]


def shape_evidence(r) -> str:
    """A curve's class, kept shape and slope with its interval across seeds."""
    return (
        f"class {r.classification} ({r['shape']}), slope {fmt(r.slope)} "
        f"{interval(r.slope_ci_low, r.slope_ci_high)}"
    )


def pair(c: pd.DataFrame, ds: str, a: str, bb: str):
    rows = c[(c.dataset == ds) & (c.a == a) & (c.b == bb)]
    return None if rows.empty else rows.iloc[0]


def sign_verdict(lo: float, hi: float, want_positive: bool = True) -> str:
    """By the 95% interval of a difference: positive, negative, or covering 0."""
    if pd.isna(lo):
        return "inconclusive (one seed)"
    if lo > 0:
        return "reproduces" if want_positive else "does not reproduce"
    if hi < 0:
        return "does not reproduce" if want_positive else "reproduces"
    return "inconclusive"


# Each claim: (title, the rule that decides it, a check). A check gets the boundaries and
# comparisons tables and the env, and returns (evidence, verdict), or None when the cells it
# needs have not run.


def _follows_on_medium_replay(b, c, env):
    # The sweep runs to 1.2× the expert reference, far past medium-replay's best episode, so
    # "follows" is judged within the data's reach: linear throughout, or a hinge whose
    # plateau starts at 80% or more of the dataset's best return.
    r = curve(b, f"{env}-medium-replay")
    if r is None:
        return None
    ev = f"{shape_evidence(r)}, Spearman {fmt(r.spearman)}, R² {fmt(r.r2)}"
    if not pd.isna(r.g_star):
        ev += (
            f"; slope to g* {fmt(r.rising_slope)}, g* = "
            f"{fmt(r.g_star_of_dataset_best)} of the dataset's best"
        )
    if r.classification == "follows":
        if not pd.isna(r.slope_ci_low) and r.slope_ci_low > 0.5:
            return ev, "reproduces"
        if not pd.isna(r.slope_ci_high) and r.slope_ci_high > 0.5:
            return ev, "inconclusive"
        return ev, "does not reproduce"
    plateau = (
        r.classification == "saturates"
        and r["shape"] == "hinge"
        and r.rising_slope >= 0.5
        and r.g_star_of_dataset_best >= 0.8
    )
    return ev, "reproduces" if plateau else "does not reproduce"


def _boundary_at_half(b, c, env):
    r = curve(b, f"{env}-medium-expert")
    if r is None:
        return None
    if r.classification != "saturates":
        return f"class {r.classification} ({r['shape']}), slope {fmt(r.slope)}: no boundary", (
            "does not reproduce"
        )
    top = r.g_star / r.g_star_of_max_target
    lo, hi = r.g_star_ci_low / top, r.g_star_ci_high / top
    ev = (
        f"class saturates ({r['shape']}), g* {fmt(r.g_star, 1)} normalized = "
        f"{fmt(r.g_star_of_max_target)} of the highest target, CI {interval(lo, hi)}; "
        f"{fmt(r.g_star_of_dataset_best)} of the dataset's best"
    )
    if lo >= 0.35 and hi <= 0.65:
        return ev, "reproduces"
    if hi < 0.35 or lo > 0.65:
        return ev, "does not reproduce"
    return ev, "inconclusive"


def _ignores_on_medium(b, c, env):
    r = curve(b, f"{env}-medium")
    if r is None:
        return None
    ev = f"{shape_evidence(r)}, rise {fmt(r.rise)} of the range"
    if r.classification == "ignores" or (not pd.isna(r.slope_ci_high) and r.slope_ci_high < 0.25):
        return ev, "reproduces"
    if not pd.isna(r.slope_ci_low) and r.slope_ci_low > 0.25:
        return ev, "does not reproduce"
    return ev, "inconclusive"


def _context(b, c, env):
    pe = pair(c, f"{env}-medium-expert", MAIN, "dt K=1")
    pr = pair(c, f"{env}-medium-replay", MAIN, "dt K=1")
    if pe is None or pr is None:
        return None
    ev = (
        f"medium-expert {fmt(pe['diff'], 1)} {interval(pe.diff_ci_low, pe.diff_ci_high, 1)}; "
        f"medium-replay {fmt(pr['diff'], 1)} {interval(pr.diff_ci_low, pr.diff_ci_high, 1)}"
    )
    first = sign_verdict(pe.diff_ci_low, pe.diff_ci_high)
    replay_same = pd.isna(pr.diff_ci_low) or pr.diff_ci_low <= 0 <= pr.diff_ci_high
    if first == "reproduces" and not replay_same:
        return ev, "partly (medium-replay differs too)"
    return ev, first


def _ddt_vs_dt(b, c, env):
    parts, verdicts = [], set()
    for level in ("medium", "medium-replay", "medium-expert"):
        p = pair(c, f"{env}-{level}", "ddt K=20", MAIN)
        if p is None:
            continue
        parts.append(
            f"{level} {fmt(p['diff'], 1)} {interval(p.diff_ci_low, p.diff_ci_high, 1)} "
            f"({fmt(100 * p.relative_diff, 0)}%), speed ×{fmt(p.train_speed_ratio)}"
        )
        worse = not pd.isna(p.diff_ci_high) and p.diff_ci_high < 0
        slower = not pd.isna(p.train_speed_ratio) and p.train_speed_ratio <= 1
        if worse or slower:
            verdicts.add("does not reproduce")
        elif pd.isna(p.diff_ci_high):
            verdicts.add("inconclusive (one seed)")
        elif pd.isna(p.train_speed_ratio):
            verdicts.add("inconclusive (no training metrics)")
        else:
            verdicts.add("reproduces")
    if not parts:
        return None
    if len(verdicts) == 1:
        return "; ".join(parts), verdicts.pop()
    if {"reproduces", "does not reproduce"} <= verdicts:
        return "; ".join(parts), "partly"
    if "does not reproduce" in verdicts:
        return "; ".join(parts), "does not reproduce"
    return "; ".join(parts), sorted(v for v in verdicts if v != "reproduces")[0]


def _dt_vs_bc(b, c, env):
    p = pair(c, f"{env}-medium-replay", MAIN, "bc K=20")
    if p is None:
        return None
    ci = interval(p.diff_ci_low, p.diff_ci_high, 1)
    return f"{fmt(p['diff'], 1)} {ci}, Welch p {fmt(p.welch_p, 3)}", sign_verdict(
        p.diff_ci_low, p.diff_ci_high
    )


CLAIMS = [
    (
        "1. medium-replay: achieved follows the target",
        "DT follows (linear, slope CI above 0.5), or rises with slope ≥ 0.5 to a plateau at "
        "≥ 0.8 of the dataset's best return",
        _follows_on_medium_replay,
    ),
    (
        "2. medium-expert: boundary near half the max target",
        "DT saturates, g*'s CI inside 0.35–0.65 of the highest target",
        _boundary_at_half,
    ),
    (
        "3. medium: barely reacts to the target",
        "DT's class is ignores, or its slope CI lies below 0.25",
        _ignores_on_medium,
    ),
    (
        "4. context matters on medium-expert, not medium-replay",
        "K=20 − K=1 > 0 on medium-expert (CI above 0); CI covers 0 on medium-replay",
        _context,
    ),
    (
        "5. DDT at least as good as DT, cheaper",
        "DDT − DT not below 0 (CI high ≥ 0) on every level, DDT trains faster",
        _ddt_vs_dt,
    ),
    ("6. DT beats BC on medium-replay", "DT − BC > 0 on medium-replay (CI above 0)", _dt_vs_bc),
]


def claims(env: str, b: pd.DataFrame, c: pd.DataFrame) -> list[tuple[str, str, str, str]]:
    """(claim, rule, evidence, verdict) for each of the six claims on one env."""
    out = []
    for title, rule, check in CLAIMS:
        got = check(b, c, env)
        out.append((title, rule, *(got if got is not None else ("not run", "–"))))
    return out


def main(report: Path) -> str:
    b = pd.read_csv(report / "tables" / "boundaries.csv")
    c = pd.read_csv(report / "tables" / "comparisons.csv")
    # reports from dtbench after v1 name the interval ci_low/ci_high and p (a paired
    # bootstrap, not Welch): read them under v1's names
    c = c.rename(columns={"ci_low": "diff_ci_low", "ci_high": "diff_ci_high", "p": "welch_p"})
    envs = sorted({d.split("-", 1)[0] for d in b.dataset})
    lines = []
    for env in envs:
        lines += [
            f"### {env}",
            "",
            "| claim | rule | evidence (95% intervals) | verdict |",
            "|---|---|---|---|",
        ]
        lines += [f"| {a} | {r} | {e} | **{v}** |" for a, r, e, v in claims(env, b, c)]
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: claims.py REPORT_DIR")
    print(main(Path(sys.argv[1])))
