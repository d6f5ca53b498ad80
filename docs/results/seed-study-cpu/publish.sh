#!/usr/bin/env bash
# Regenerate this folder's report and FINDINGS.md's generated sections (between the
# <!-- claims -->, <!-- modes --> and <!-- rtg --> markers) from a study directory. Run from the repo root:
#   bash docs/results/seed-study-cpu/publish.sh [STUDY_DIR]   (default ~/.dtbench/studies/seed-study-cpu)
# The per-claim paragraphs are prose: re-read them against the new tables.
set -euo pipefail
study=${1:-$HOME/.dtbench/studies/seed-study-cpu}
here=docs/results/seed-study-cpu
py=.venv/bin/python
.venv/bin/dtbench report "$study/runs" --out "$here/report" --force
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
$py "$here/claims.py" "$here/report" > "$tmp/claims.md"
$py "$here/modes.py" "$study/runs" > "$tmp/modes.md"
# the action probe on every medium-replay dataset with runs (DDT's collapse, claim 5)
replay=$(cd "$study/runs" && ls -d */sweep | sed -n 's/__.*//p' | sort -u | grep -- '-medium-replay$')
$py "$here/rtg_response.py" "$study/runs" $replay > "$tmp/rtg.md"
$py - "$here/FINDINGS.md" "$tmp" <<'PY'
import os, re, sys
path, tmp = sys.argv[1], sys.argv[2]
s = open(path).read()
for tag in ("claims", "modes", "rtg"):
    body = open(f"{tmp}/{tag}.md").read().strip()
    s = re.sub(rf"(<!-- {tag} -->\n).*?(<!-- /{tag} -->)",
               lambda m: m.group(1) + body + "\n" + m.group(2), s, flags=re.S)
open(path + ".tmp", "w").write(s)
os.replace(path + ".tmp", path)
PY
echo "regenerated $here/report and FINDINGS.md's tables"
