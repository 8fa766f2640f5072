#!/usr/bin/env bash
# The runs still to make for the records, in the order they are wanted, on two lanes (one core each).
#
#   bash scripts/grid_queue.sh a     # lane a: the paper's grids (issue 20), Navigation's
#   bash scripts/grid_queue.sh b     # lane b: moving worlds (issue 24), Fetch's grids (issue 20), improvements (issue 22)
#   bash scripts/grid_queue.sh list  # print both lanes' commands
#
# Every command resumes: a run whose record is committed is not trained or evaluated again, so a
# lane started on a fresh clone skips what is done and goes on with the first unfinished run. Each
# finished run's record lands in results/ as it comes in; commit them with scripts/commit_records.sh. Runs are at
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
  "experiment run id_fraction --envs navigation"
  "experiment run alpha --envs navigation"
  "experiment run noise --envs navigation"
  "experiment run planning_cost --envs navigation"
)
LANE_B=(
  "experiment run moving --envs maze --planning anchored"
  "experiment run moving --envs maze --deviation plan"
  "experiment run moving --envs doorkey --planning anchored"
  "experiment run moving --envs doorkey --deviation plan"
  "reproduce --envs doorkey --interrupt true"
  "experiment run moving --envs navigation"
  "reproduce --envs navigation --stall true"
  "training.oracle_bound results --env navigation --run alpha0.5_noise0_id0.5_h4_none_t240000_stall"
  "experiment run moving --envs navigation --planning async"
  # Issue 20: Fetch's grids, on this lane so that they run beside Navigation's on lane a.
  "experiment run id_fraction --envs fetch"
  "experiment run alpha --envs fetch"
  "experiment run noise --envs fetch"
  "experiment run planning_cost --envs fetch"
  # Issue 20: Table 1 in the fast training mode (docs/benchmarks.md), the check before it may be a default.
  "reproduce --n-envs 8 --update flat"
  "training.oracle_bound results --env navigation --run alpha0.5_noise0_id0.5_h4_none_t240000_envs8_updflat"
  "training.oracle_bound results --env fetch --run alpha0.5_noise0_id0.5_h4_none_t60000_envs8_updflat"
  "reproduce --envs fetch --timesteps 120000"
  "training.oracle_bound results --env fetch --run alpha0.5_noise0_id0.5_h4_none_t120000"
  "reproduce --envs maze --prior 3 --prior-unit true"
  "experiment run improvements --envs navigation,boxpush,fetch"
  # A continuous env's improvement row has a gain share once its run has its own oracle interval.
  "training.oracle_bound results --env navigation --run alpha0.5_noise0_id0.5_h4_none_t240000_id0.50_n10000_dev0.25_e30_b64_m4_boot"
  "training.oracle_bound results --env navigation --run alpha0.5_noise0_id0.5_h4_none_t240000_id0.50_n10000_dev0.25_e30_b64_m4_prior3"
  "training.oracle_bound results --env navigation --run alpha0.5_noise0_id0.5_h4_none_t240000_id0.50_n10000_dev0.25_e30_b64_m4_prior3u"
  "training.oracle_bound results --env fetch --run alpha0.5_noise0_id0.5_h4_none_t60000_id0.50_n2000_dev0.25_e30_b64_m4_prior3"
  "training.oracle_bound results --env fetch --run alpha0.5_noise0_id0.5_h4_none_t60000_id0.50_n2000_dev0.25_e30_b64_m4_prior3u"
  "experiment report improvements"
  # Issue 24, beyond what it asks: Navigation's re-anchored plans (docs/moving.md "What is left").
  "experiment run moving --envs navigation --planning anchored"
)

# An entry is the arguments of `python -m training` (the common ones added), or a whole module
# command of its own (`training.oracle_bound ...`, its own arguments).
arguments_of() {
  case "$1" in
    training.*) echo "$1" ;;
    *) echo "training $1 ${COMMON[*]}" ;;
  esac
}

case "${1:-}" in
  a) lane=("${LANE_A[@]}") ;;
  b) lane=("${LANE_B[@]}") ;;
  list)
    for c in "${LANE_A[@]}"; do echo "a: python -m $(arguments_of "$c")"; done
    for c in "${LANE_B[@]}"; do echo "b: python -m $(arguments_of "$c")"; done
    exit 0
    ;;
  *)
    echo "usage: bash scripts/grid_queue.sh a|b|list (got '${1:-}')" >&2
    exit 2
    ;;
esac
for c in "${lane[@]}"; do
  echo "== $(date -u +%FT%TZ) python -m $(arguments_of "$c")"
  # shellcheck disable=SC2046  # the command's words are meant to split
  nice -n 5 "$PY" -m $(arguments_of "$c")
done
echo "== $(date -u +%FT%TZ) lane ${1} done"
