#!/usr/bin/env bash
# Starts the three nodes as separate processes, no ROS install needed; Ctrl-C stops them all.
#   launch_scripts/run_nodes.sh                      # sim at 600x400, estimator, controller
#   CARTPOLE_BIN=path/to/cartpole launch_scripts/run_nodes.sh --width 128 --height 128
# Extra arguments go to the camera-sim node. Set NO_SIM=1 to run only the estimator and the
# controller (for a real camera publishing on /cartpole/image_raw). On a machine that must not
# put DDS on its network, wrap it: launch_scripts/netns-run launch_scripts/run_nodes.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
bin="${CARTPOLE_BIN:-$here/../target/release/cartpole}"
[ -x "$bin" ] || { echo "run_nodes: no binary at $bin (cargo build --release, or set CARTPOLE_BIN)" >&2; exit 1; }
pids=()
stop() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait
}
trap stop INT TERM EXIT
"$bin" node estimator --image-reliability reliable & pids+=($!)
"$bin" node controller & pids+=($!)
if [ "${NO_SIM:-0}" != 1 ]; then
  "$bin" node camera-sim "$@" & pids+=($!)
fi
wait -n
