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


def claims(env: str, b: pd.DataFrame, c: pd.DataFrame) -> list[tuple[str, str, str, str]]:
    out = []
    mr, me, m = f"{env}-medium-replay", f"{env}-medium-expert", f"{env}-medium"

    r = curve(b, mr)
    # The sweep runs to 1.2× the expert reference, far past medium-replay's best episode, so
    # "follows" is judged within the data's reach: linear throughout, or a hinge whose
    # plateau starts at 80% or more of the dataset's best return.
    rule = (
        "DT follows (linear, slope CI above 0.5), or rises with slope ≥ 0.5 to a plateau at "
        "≥ 0.8 of the dataset's best return"
    )
    if r is None:
        out.append(("1. medium-replay: achieved follows the target", rule, "not run", "–"))
    else:
        ev = (
            f"class {r.classification} ({r['shape']}), slope {fmt(r.slope)} "
            f"{interval(r.slope_ci_low, r.slope_ci_high)}, Spearman {fmt(r.spearman)}, "
            f"R² {fmt(r.r2)}"
        )
        if not pd.isna(r.g_star):
            ev += (
                f"; slope to g* {fmt(r.rising_slope)}, g* = "
                f"{fmt(r.g_star_of_dataset_best)} of the dataset's best"
            )
        if r.classification == "follows":
            if not pd.isna(r.slope_ci_low) and r.slope_ci_low > 0.5:
                v = "reproduces"
            elif not pd.isna(r.slope_ci_high) and r.slope_ci_high > 0.5:
                v = "inconclusive"
            else:
                v = "does not reproduce"
        elif (
            r.classification == "saturates"
            and r["shape"] == "hinge"
            and r.rising_slope >= 0.5
            and r.g_star_of_dataset_best >= 0.8
        ):
            v = "reproduces"
        else:
            v = "does not reproduce"
        out.append(("1. medium-replay: achieved follows the target", rule, ev, v))

    r = curve(b, me)
    rule = "DT saturates, g*'s CI inside 0.35–0.65 of the highest target"
    if r is None:
        out.append(("2. medium-expert: boundary near half the max target", rule, "not run", "–"))
    else:
        if r.classification == "saturates":
            mx = r.g_star / r.g_star_of_max_target
            lo, hi = r.g_star_ci_low / mx, r.g_star_ci_high / mx
            ev = (
                f"class saturates ({r['shape']}), g* {fmt(r.g_star, 1)} normalized = "
                f"{fmt(r.g_star_of_max_target)} of the highest target, CI "
                f"{interval(lo, hi)}; {fmt(r.g_star_of_dataset_best)} of the dataset's best"
            )
            if lo >= 0.35 and hi <= 0.65:
                v = "reproduces"
            elif hi < 0.35 or lo > 0.65:
                v = "does not reproduce"
            else:
                v = "inconclusive"
        else:
            ev = f"class {r.classification} ({r['shape']}), slope {fmt(r.slope)}: no boundary"
            v = "does not reproduce"
        out.append(("2. medium-expert: boundary near half the max target", rule, ev, v))

    r = curve(b, m)
    rule = "DT's class is ignores, or its slope CI lies below 0.25"
    if r is None:
        out.append(("3. medium: barely reacts to the target", rule, "not run", "–"))
    else:
        ev = (
            f"class {r.classification} ({r['shape']}), slope {fmt(r.slope)} "
            f"{interval(r.slope_ci_low, r.slope_ci_high)}, rise {fmt(r.rise)} of the range"
        )
        if r.classification == "ignores" or (
            not pd.isna(r.slope_ci_high) and r.slope_ci_high < 0.25
        ):
            v = "reproduces"
        elif not pd.isna(r.slope_ci_low) and r.slope_ci_low > 0.25:
            v = "does not reproduce"
        else:
            v = "inconclusive"
        out.append(("3. medium: barely reacts to the target", rule, ev, v))

    pe, pr = pair(c, me, MAIN, "dt K=1"), pair(c, mr, MAIN, "dt K=1")
    rule = "K=20 − K=1 > 0 on medium-expert (CI above 0); CI covers 0 on medium-replay"
    if pe is None or pr is None:
        out.append(("4. context matters on medium-expert, not medium-replay", rule, "not run", "–"))
    else:
        ev = (
            f"medium-expert {fmt(pe['diff'], 1)} {interval(pe.diff_ci_low, pe.diff_ci_high, 1)}; "
            f"medium-replay {fmt(pr['diff'], 1)} {interval(pr.diff_ci_low, pr.diff_ci_high, 1)}"
        )
        first = sign_verdict(pe.diff_ci_low, pe.diff_ci_high)
        second = pd.isna(pr.diff_ci_low) or pr.diff_ci_low <= 0 <= pr.diff_ci_high
        v = first if (first != "reproduces" or second) else "partly (medium-replay differs too)"
        out.append(("4. context matters on medium-expert, not medium-replay", rule, ev, v))

    rule = "DDT − DT not below 0 (CI high ≥ 0) on every level, DDT trains faster"
    parts, verdicts = [], []
    for ds in (m, mr, me):
        p = pair(c, ds, "ddt K=20", MAIN)
        if p is None:
            continue
        parts.append(
            f"{ds.split('-', 1)[1]} {fmt(p['diff'], 1)} "
            f"{interval(p.diff_ci_low, p.diff_ci_high, 1)} ({fmt(100 * p.relative_diff, 0)}%), "
            f"speed ×{fmt(p.train_speed_ratio)}"
        )
        worse = not pd.isna(p.diff_ci_high) and p.diff_ci_high < 0
        faster = not pd.isna(p.train_speed_ratio) and p.train_speed_ratio > 1
        verdicts.append("does not reproduce" if worse or not faster else "reproduces")
    if not parts:
        out.append(("5. DDT at least as good as DT, cheaper", rule, "not run", "–"))
    else:
        v = verdicts[0] if len(set(verdicts)) == 1 else "partly"
        out.append(("5. DDT at least as good as DT, cheaper", rule, "; ".join(parts), v))

    p = pair(c, mr, MAIN, "bc K=20")
    rule = "DT − BC > 0 on medium-replay (CI above 0)"
    if p is None:
        out.append(("6. DT beats BC on medium-replay", rule, "not run", "–"))
    else:
        ci = interval(p.diff_ci_low, p.diff_ci_high, 1)
        ev = f"{fmt(p['diff'], 1)} {ci}, Welch p {fmt(p.welch_p, 3)}"
        out.append(
            (
                "6. DT beats BC on medium-replay",
                rule,
                ev,
                sign_verdict(p.diff_ci_low, p.diff_ci_high),
            )
        )
    return out


def main(report: Path) -> str:
    b = pd.read_csv(report / "tables" / "boundaries.csv")
    c = pd.read_csv(report / "tables" / "comparisons.csv")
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
