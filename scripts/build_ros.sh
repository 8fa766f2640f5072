#!/usr/bin/env bash
# Build the ROS 2 workspace (ros_ws/src: wtp_msgs + the ament_python packages)
# with colcon, using ROS 2 Jazzy installed from the PyPI `ros-jazzy-*` wheels
# into a Python venv (see requirements-ros.txt and docs/ros_build.md).
#
# Usage: scripts/build_ros.sh [VENV]      (default: <repo>/.venv)
#
# Environment knobs:
#   WTP_ROS_WS=<dir>      workspace to build (default: <repo>/ros_ws)
#   WTP_ROS_FORCE=1       rebuild even if nothing changed since the last build
#   WTP_ROS_VERBOSE=1     show colcon's output live
#
# Output goes to <ws>/build, <ws>/install and <ws>/log only (nothing is written
# into src). On success it prints one line; on failure the whole colcon output.
# The last output is kept in <ws>/log/build_ros.last.log.
#
# Runtime (see docs/ros_build.md): before starting Python, either
#   export AMENT_PREFIX_PATH=<venv>; . <ws>/install/setup.sh
# or, for wtp_msgs alone, at least
#   PYTHONPATH=<ws>/install/wtp_msgs/lib/python3.11/site-packages
#   LD_LIBRARY_PATH=<ws>/install/wtp_msgs/lib[:existing]
# LD_LIBRARY_PATH must be in the environment when the process starts: setting
# os.environ inside Python is too late (rclpy then fails with "invalid
# allocator" when it creates a publisher/subscription of a wtp_msgs type).
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${1:-$repo_root/.venv}"
if [[ ! -x "$venv/bin/python" ]]; then
  echo "build_ros.sh: no Python venv at '$venv' (expected $venv/bin/python)" >&2
  exit 2
fi
venv="$(cd "$venv" && pwd)"
ws="${WTP_ROS_WS:-$repo_root/ros_ws}"
ws="$(cd "$ws" && pwd)"
py="$venv/bin/python"
colcon="$venv/bin/colcon"

for f in "$colcon" "$venv/share/ament_cmake_core/cmake/ament_cmake_core-extras.cmake" \
         "$venv/share/rosidl_default_generators/package.xml"; do
  if [[ ! -e "$f" ]]; then
    echo "build_ros.sh: '$f' missing: install requirements-ros.txt into $venv first" >&2
    exit 2
  fi
done

# --- Environment: the venv is the only underlay. -------------------------------
# Drop whatever a previously sourced workspace or ROS install left behind, so
# colcon does not see our own packages twice and CMake finds only the venv.
unset COLCON_PREFIX_PATH ROS_DISTRO ROS_VERSION ROS_PYTHON_VERSION PYTHONPATH
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE  # let the venv's .pth hook set LD_LIBRARY_PATH
unset LD_LIBRARY_PATH
export AMENT_PREFIX_PATH="$venv"
export CMAKE_PREFIX_PATH="$venv"
export PATH="$venv/bin:$PATH"
export PYTHONDONTWRITEBYTECODE=1       # keep __pycache__ out of the source tree
export COLCON_HOME="$ws/build/.colcon_home"  # ignore a user's ~/.colcon defaults
mkdir -p "$COLCON_HOME"

# --- Skip when nothing changed. ------------------------------------------------
# Fingerprint: every file under src (path + content), this script, the venv
# path, and the installed ROS/colcon wheel versions. The stamp lives in the
# install tree, so deleting install/ forces a rebuild.
fingerprint() {
  {
    echo "venv=$venv"
    sha256sum "${BASH_SOURCE[0]}" | cut -d' ' -f1
    (cd "$ws" && find src -type f ! -path '*/__pycache__/*' ! -name '*.pyc' -print0 \
      | LC_ALL=C sort -z | xargs -0r sha256sum)
    ls "$venv"/lib/python3*/site-packages | grep -E '^(ros_|colcon_|catkin_pkg).*\.dist-info$' | LC_ALL=C sort
  } | sha256sum | cut -d' ' -f1
}
stamp="$ws/install/.wtp_build_stamp"
fp="$(fingerprint)"
if [[ "${WTP_ROS_FORCE:-0}" != 1 && -f "$stamp" && -f "$ws/install/setup.sh" \
      && "$(cat "$stamp")" == "$fp" ]]; then
  echo "build_ros.sh: $ws up to date (WTP_ROS_FORCE=1 to rebuild)"
  exit 0
fi

# --- Build. --------------------------------------------------------------------
# --symlink-install: ament_python packages are installed with `setup.py develop`
# (source files linked, no copy); verified to work with colcon-python-setup-py
# and setuptools<80 here and to leave no egg-info in src.
colcon_args=(
  --log-base "$ws/log"
  build
  --base-paths "$ws/src"
  --build-base "$ws/build"
  --install-base "$ws/install"
  --symlink-install
  --cmake-args
    "-DPython3_EXECUTABLE=$py"
    -DBUILD_TESTING=OFF
)
# No CMAKE_BUILD_TYPE on purpose: the generated message libraries are only
# marshalling code; an unoptimised build took 42 s here vs 55 s for Release.
mkdir -p "$ws/log"
out="$ws/log/build_ros.last.log"
start=$SECONDS
rm -f "$stamp"
set +e
if [[ "${WTP_ROS_VERBOSE:-0}" == 1 ]]; then
  (cd "$ws" && "$colcon" "${colcon_args[@]}") 2>&1 | tee "$out"
  rc=${PIPESTATUS[0]}
else
  (cd "$ws" && "$colcon" "${colcon_args[@]}") >"$out" 2>&1
  rc=$?
fi
set -e

if [[ $rc -ne 0 ]]; then
  echo "build_ros.sh: colcon build FAILED (rc=$rc). Output:" >&2
  cat "$out" >&2
  exit "$rc"
fi

echo "$fp" >"$stamp"
# colcon keeps one log directory per run: keep the newest five.
find "$ws/log" -mindepth 1 -maxdepth 1 -type d -name 'build_*' -printf '%f\n' \
  | LC_ALL=C sort -r | tail -n +6 | while read -r d; do rm -rf -- "${ws:?}/log/$d"; done
pkgs="$(cd "$ws/install" && find . -mindepth 1 -maxdepth 1 -type d -printf '%f ' | xargs -n1 | LC_ALL=C sort | xargs)"
echo "build_ros.sh: built [$pkgs] in $((SECONDS - start))s -> $ws/install (source $ws/install/setup.sh)"
