#!/usr/bin/env bash
# The EKF's robustness table: closed-loop evaluation of the estimated-state agent with and
# without the filter, on a clean camera, with 10 % of frames dropped, and with pixel noise.
# Usage: scripts/robustness.sh [EPISODES] [OUT_DIR]   (needs a release build)
set -euo pipefail
episodes="${1:-50}"
out="${2:-runs/robustness}"
bin="${CARTPOLE_BIN:-$(dirname "$0")/../target/release/cartpole}"
mkdir -p "$out"
for camera in "clean::" "drop10:--drop-frames:0.1" "noise10:--pixel-noise:10" "noise25:--pixel-noise:25"; do
  IFS=: read -r name flag value <<<"$camera"
  for filter in none ekf; do
    extra=()
    [ -n "$flag" ] && extra=("$flag" "$value")
    "$bin" --log warn evaluate --episodes "$episodes" --no-filtered-agent --filter "$filter" \
      "${extra[@]}" --plots "$out/plots_${name}_${filter}" --json "$out/${name}_${filter}.json" >/dev/null
    echo "done $name $filter"
  done
done
python3 - "$out" <<'PY'
import json, sys, os
out = sys.argv[1]
print(f"{'camera':<10} {'filter':<6} {'estimate RMSE % (x, x_dot, theta, theta_dot)':<46} {'agent saw RMSE %':<32} {'MAE %':<30} reach 500")
for name in ["clean", "drop10", "noise10", "noise25"]:
    for f in ["none", "ekf"]:
        r = json.load(open(os.path.join(out, f"{name}_{f}.json")))
        e = r["estimator"]["rmse_pct"]; a = r["agents"]["estimated_state"]
        o = a["observation_rmse_pct"]; m = a["mae_pct"]
        fmt = lambda d: " / ".join(f"{d[k]:.2f}" for k in ["x", "x_dot", "theta", "theta_dot"])
        print(f"{name:<10} {f:<6} {fmt(e):<46} {fmt(o):<32} {fmt(m):<30} {100*a['success_rate']:.0f} %")
PY
