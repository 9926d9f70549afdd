#!/usr/bin/env bash
# The rclpy interop checks, run inside a loopback-only network namespace by tests/ros_interop.rs:
# our three nodes as separate processes, real ROS 2 (rclpy on Fast DDS) probing them.
# Usage: run_interop.sh CARTPOLE_BIN VENV_DIR
set -euo pipefail
bin="$1"
venv="$2"
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
py="$venv/bin/python"
export FASTDDS_DEFAULT_PROFILES_FILE="$repo/launch_scripts/fastdds_big_buffers.xml"
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
logs="$(mktemp -d)"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT

"$bin" --log warn node camera-sim --width 600 --height 400 >"$logs/sim.json" 2>"$logs/sim.log" &
pids+=($!)
"$bin" --log warn node estimator --image-reliability reliable >"$logs/est.json" 2>"$logs/est.log" &
pids+=($!)
"$bin" --log warn node controller >"$logs/ctl.json" 2>"$logs/ctl.log" &
ctl=$!
pids+=($ctl)

"$py" "$here/rclpy_probe.py" graph --timeout 30
"$py" "$here/rclpy_probe.py" values --seconds 6 --width 600 --height 400
kill -INT "$ctl"
wait "$ctl" || true
"$py" "$here/rclpy_probe.py" command --seconds 6
