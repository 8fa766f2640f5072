#!/usr/bin/env bash
# Run a command with the ROS 2 environment of this workspace: the venv as the ROS underlay and
# ros_ws/install on top. rclpy needs LD_LIBRARY_PATH set before the process starts, which is
# why this is a wrapper and not something Python can do for itself.
#   scripts/ros_env.sh .venv/bin/python -m pytest
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ ! -f "$root/ros_ws/install/setup.sh" ]]; then
  echo "ros_env.sh: $root/ros_ws/install/setup.sh missing: run scripts/setup.sh first" >&2
  exit 2
fi
export AMENT_PREFIX_PATH="$root/.venv"
# shellcheck disable=SC1091
set +u; . "$root/ros_ws/install/setup.sh"; set -u
# rclpy refuses to start without a log directory; keep its logs out of $HOME by default.
export ROS_LOG_DIR="${ROS_LOG_DIR:-${TMPDIR:-/tmp}/wtp_ros_log}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec "$@"
