#!/usr/bin/env bash
# The runs still to make for the records, in the order they are wanted, on two lanes (one core each).
#
#   bash scripts/grid_queue.sh a     # lane a: the paper's grids (issue 20)
#   bash scripts/grid_queue.sh b     # lane b: moving worlds (issue 24) and improvements (issue 22)
#   bash scripts/grid_queue.sh list  # print both lanes' commands
#
# Every command resumes: a run whose record is committed is not trained or evaluated again, so a
# lane started on a fresh clone skips what is done and goes on with the first unfinished run. Each
# finished run's record lands in results/ as it comes in; commit them (docs/records.md). Runs are at
# nice 5 so that interactive work keeps the machine. `python -m training experiment estimate NAME
# --envs ... --seeds 5` says how long each one is.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
COMMON=(--seeds 5 --workers 1 --out results --no-progress)

LANE_A=(
  "experiment run ablations --envs boxpush"
  "experiment run joint_training --envs boxpush"
  "experiment run ablations --envs navigation,fetch"
  "experiment run id_fraction --envs navigation,fetch"
  "experiment run alpha --envs navigation,fetch"
  "experiment run noise --envs navigation,fetch"
  "experiment run planning_cost --envs navigation,fetch"
)
LANE_B=(
  "experiment run moving --envs maze --planning anchored"
  "experiment run moving --envs maze --deviation plan"
  "experiment run moving --envs doorkey --planning anchored"
  "experiment run moving --envs doorkey --deviation plan"
  "experiment run moving --envs navigation"
  "reproduce --envs navigation --stall true"
  "experiment run moving --envs navigation --planning async"
  "reproduce --envs fetch --timesteps 120000"
  "reproduce --envs maze --prior 3 --prior-unit true"
  "experiment run improvements --envs navigation,boxpush,fetch"
)

case "${1:-}" in
  a) lane=("${LANE_A[@]}") ;;
  b) lane=("${LANE_B[@]}") ;;
  list)
    for c in "${LANE_A[@]}"; do echo "a: python -m training $c ${COMMON[*]}"; done
    for c in "${LANE_B[@]}"; do echo "b: python -m training $c ${COMMON[*]}"; done
    exit 0
    ;;
  *)
    echo "usage: bash scripts/grid_queue.sh a|b|list (got '${1:-}')" >&2
    exit 2
    ;;
esac
for c in "${lane[@]}"; do
  echo "== $(date -u +%FT%TZ) python -m training $c"
  # shellcheck disable=SC2086  # the command's words are meant to split
  nice -n 5 "$PY" -m training $c "${COMMON[@]}"
done
echo "== $(date -u +%FT%TZ) lane ${1} done"
