"""Part 1's runs recorded their dataset by the file's hash, which changes when the same data
are collected again (the file holds the collection time). Its seed-2 cells ran in a later
session, on datasets collected again, so the report split each configuration into a
2-seed and a 1-seed group. dtbench now records a content fingerprint (env, level and the
transition arrays). This rewrites part 1's records to it, once, with the evidence:

    python docs/results/seed-study-v2/refingerprint.py docs/results/seed-study-v2/budget

- the dataset file in the study's datasets/ must have the file hash some runs recorded
  (they trained on exactly this file), and its content fingerprint is computed from it;
- a run that recorded another file hash for the same env and level gets that content
  fingerprint only if everything its run.json measured on its data — transitions,
  episodes, min / max / mean return and the 11 + 11 state means and stds, to full float
  precision — equals what the runs on this file measured; otherwise it is left alone.
Each rewritten run.json keeps the old hash as `dataset.file_fingerprint`; each of its
sweeps' sweep.json is rewritten to the same fingerprint.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dtbench.data.format import load
from dtbench.fsutil import write_json
from dtbench.train.rundir import content_fingerprint, file_fingerprint

STATS = ("transitions", "episodes", "return_max", "return_min", "return_mean")


def measured(meta: dict) -> list:
    return [meta["dataset"].get(k) for k in STATS] + meta["state_mean"] + meta["state_std"]


def main(study: Path) -> list[str]:
    runs = {p.parent: json.loads(p.read_text()) for p in sorted(study.glob("runs/*/run.json"))}
    said = []
    for ds in sorted((study / "datasets").glob("*.hdf5")):
        file_fp = file_fingerprint(ds)
        on_file = [m for m in runs.values() if m["dataset"]["fingerprint"] == file_fp]
        if not on_file:
            said.append(f"{ds.name}: no run trained on this very file; nothing rewritten")
            continue
        data = load(ds)
        content = content_fingerprint(data)
        evidence = measured(on_file[0])
        for run, meta in runs.items():
            d = meta["dataset"]
            if (d["env_id"], d["level"]) != (data.env_id, data.level):
                continue
            if not d["fingerprint"].startswith("sha256:"):
                continue
            if measured(meta) != evidence:
                said.append(f"{run.name}: its data measured otherwise; left alone")
                continue
            meta["dataset"] = {**d, "fingerprint": content, "file_fingerprint": d["fingerprint"]}
            write_json(run / "run.json", meta)
            for sweep in sorted(run.glob("sweep*/sweep.json")):
                s = json.loads(sweep.read_text())
                s["protocol"]["dataset_fingerprint"] = content
                write_json(sweep, s)
            how = "this file" if d["fingerprint"] == file_fp else "the same data, measured"
            said.append(f"{run.name}: {d['fingerprint'][:19]}… -> {content[:20]}… ({how})")
    return said


if __name__ == "__main__":
    if len(sys.argv) != 2 or not (Path(sys.argv[1]) / "runs").is_dir():
        print("usage: refingerprint.py STUDY_DIR (a study directory with runs/)", file=sys.stderr)
        sys.exit(2)
    print("\n".join(main(Path(sys.argv[1]))))
