#!/usr/bin/env bash
# Commit the records that running grids have finished so far (docs/records.md, "Committing records as
# they come in"): rebuild every experiment report and every quoted table from the records, stage
# results/ (without the seed folders of runs still in progress), README.md and docs/, check, commit.
#
#   bash scripts/commit_records.sh "Records: ..."   # all of it, then `git commit -m MESSAGE`
#   bash scripts/commit_records.sh                  # all but the commit
#
# Stages README.md and docs/ whole (their quoted tables are rewritten here and must go in with the
# records): commit other edits there first. Exits non-zero, committing nothing, when the check fails
# (for example a seed that finished while this ran: run it again).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
"$PY" -m training records refresh > /dev/null
"$PY" -m training tables --write --check README.md docs/*.md
git add README.md docs results
# A run in progress is a seed folder without eval.json (written last): leave it for a later commit.
for d in $(git diff --cached --name-only -- results | grep "/seed_[0-9]*/" | sed 's|\(.*/seed_[0-9]*\)/.*|\1|' | sort -u); do
  [ -f "$d/eval.json" ] || git reset -q -- "$d"
done
bulk=$(git diff --cached --name-only -- results | grep -E '\.(pt|npz|zip|mcap)$' || true)
if [ -n "$bulk" ]; then
  echo "commit_records.sh: bulk staged (results/.gitignore should keep it out): $bulk" >&2
  exit 1
fi
"$PY" -m training records check
if [ $# -gt 0 ]; then git commit -q -m "$1" && git log --oneline -1; fi
