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
  local rc=$?
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  # A failed check names what it saw; the nodes' own logs say why.
  if [ "$rc" != 0 ]; then
    for f in "$logs"/*.log; do echo "--- $(basename "$f") (last 20 lines)" >&2; tail -n 20 "$f" >&2; done
  fi
}
trap cleanup EXIT

"$bin" --log warn node camera-sim --width 600 --height 400 >"$logs/sim.json" 2>"$logs/sim.log" &
sim=$!
pids+=($sim)
"$bin" --log warn node estimator --image-reliability reliable --filter ekf >"$logs/est.json" 2>"$logs/est.log" &
pids+=($!)
"$bin" --log warn node controller >"$logs/ctl.json" 2>"$logs/ctl.log" &
ctl=$!
pids+=($ctl)

"$py" "$here/rclpy_probe.py" graph --timeout 30
"$py" "$here/rclpy_probe.py" values --seconds 6 --width 600 --height 400 --want-covariance
"$py" "$here/rclpy_probe.py" rosout --seconds 5
# Health from rclpy: OK from each node, then the camera stops and the estimator says ERROR; a
# new camera takes its place for the checks after.
"$py" "$here/rclpy_probe.py" diagnostics --sim-pid "$sim"
wait "$sim" || true
"$bin" --log warn node camera-sim --width 600 --height 400 >"$logs/sim2.json" 2>"$logs/sim2.log" &
pids+=($!)
# The shipped rclpy tool, as a user without ros2cli runs it.
tool="$repo/launch_scripts/ros_tool.py"
"$py" "$tool" node list | tee "$logs/nodes.txt" >&2
"$py" "$tool" topic list -t | tee "$logs/topics.txt" >&2
"$py" "$tool" topic echo /cartpole/estimated_state --count 2 | tee "$logs/echo.txt" >&2
"$py" - "$logs" <<'PY'
import json, sys, re
logs = sys.argv[1]
nodes = open(f"{logs}/nodes.txt").read().split()
topics = open(f"{logs}/topics.txt").read()
echo = open(f"{logs}/echo.txt").read()
ok = {"/cartpole/camera_sim", "/cartpole/estimator", "/cartpole/controller"} <= set(nodes) \
    and "/cartpole/estimated_state [cartpole_msgs/msg/CartPoleState]" in topics \
    and echo.count("---") == 2 and re.search(r"^theta_dot: -?[0-9.e-]+$", echo, re.M) is not None
print(json.dumps({"ok": ok, "check": "tool", "nodes": nodes}))
sys.exit(0 if ok else 1)
PY
kill -INT "$ctl"
wait "$ctl" || true
# The sim follows one commander: it lets go of the stopped controller when the graph reports
# its writer disposed, or else after 1 s of silence (--publisher-silence-ms), and refuses
# rclpy's commands until then (CI once saw 8 of 148 refused, before the sim watched the graph).
# The probe starts after that second: this check is about rclpy, not about the handover.
sleep 1.5
"$py" "$here/rclpy_probe.py" command --seconds 6
