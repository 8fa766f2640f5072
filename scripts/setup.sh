#!/usr/bin/env bash
# Create or update everything the project needs, idempotently:
#   .venv (Python 3.11) with torch==2.13.0, requirements.txt, requirements-ros.txt,
#   the four ament_python packages installed editable, and the colcon build of ros_ws.
# Re-running is cheap: pip is skipped while the requirement files are unchanged, and
# scripts/build_ros.sh skips colcon while ros_ws/src is unchanged.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
python="${PYTHON:-python3}"

if ! "$python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
  echo "setup.sh: Python 3.11 is required (the ros-jazzy wheels are cp311); '$python' is $("$python" --version 2>&1)" >&2
  exit 2
fi
if [[ ! -x "$venv/bin/python" ]]; then
  echo "setup.sh: creating $venv"
  "$python" -m venv "$venv"
fi

stamp="$venv/.wtp_requirements.sha256"
want="$(cat "$root/requirements.txt" "$root/requirements-ros.txt" "$root"/ros_ws/src/*/setup.py | sha256sum | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
  echo "setup.sh: installing pinned requirements into $venv (first time: a few minutes)"
  log="$venv/setup.log"
  : > "$log"
  pip() {
    if ! "$venv/bin/python" -m pip install --disable-pip-version-check "$@" >>"$log" 2>&1; then
      echo "setup.sh: 'pip install $*' failed; last lines of $log:" >&2
      tail -n 30 "$log" >&2
      exit 1
    fi
  }
  pip torch==2.13.0             # first and alone: keeps the CPU wheel (see requirements.txt)
  pip -r "$root/requirements.txt"
  pip -r "$root/requirements-ros.txt"
  editable=()
  for pkg in "$root"/ros_ws/src/wtp_*/setup.py; do editable+=(-e "$(dirname "$pkg")"); done
  pip --no-deps "${editable[@]}"
  echo "$want" > "$stamp"
fi

"$root/scripts/build_ros.sh" "$venv"
