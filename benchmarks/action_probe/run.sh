#!/usr/bin/env bash
# One probe of docs/ros_action.md: a probe action server and its client in two processes, on the
# built workspace (wtp_msgs/action/Plan), in a private domain; the client prints one JSON line.
# usage: [SRV_EXTRA=...] benchmarks/action_probe/run.sh DOMAIN SERVER_EXE MODE GROUP [client args...]
#   e.g. benchmarks/action_probe/run.sh 77 single async default --n 200 --k 3
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
export ROS_DOMAIN_ID=$1
dom=$1; sexe=$2; mode=$3; grp=$4; shift 4
logs="$(mktemp -d /tmp/wtp_action_probe.XXXXXX)"
export ROS_LOG_DIR="$logs/roslog"
"$repo/scripts/ros_env.sh" "$repo/.venv/bin/python" "$here/server.py" "$sexe" "$mode" --group "$grp" ${SRV_EXTRA:-} \
  > "$logs/server.log" 2>&1 &
spid=$!
timeout -k 3 50 "$repo/scripts/ros_env.sh" "$repo/.venv/bin/python" "$here/client.py" --tag "${sexe}/${mode}/${grp}" "$@" \
  2> "$logs/client.err" || echo "client failed: $logs/client.err" >&2
# an EventsExecutor server ignores SIGINT/SIGTERM (docs/ros_action.md): SIGKILL it after a second
kill -INT $spid 2>/dev/null || true; sleep 1; kill -KILL $spid 2>/dev/null || true; wait $spid 2>/dev/null || true
