#!/usr/bin/env bash
# The estimator through each camera of docs/cameras/: RMSE % on held-out random-action episodes
# (seeded starts and targeted starts together), as a markdown table (docs/cameras.md).
# Usage: scripts/camera_robustness.sh [MODEL_DIR] [EPISODES]   (default: the shipped model, 30)
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
model="${1:-$repo/models/estimator}"
episodes="${2:-30}"
bin="${CARGO_TARGET_DIR:-$repo/target}/release/cartpole"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
echo "| camera | x | x_dot | theta | theta_dot |"
echo "|---|---|---|---|---|"
for cam in none "$repo"/docs/cameras/*.toml; do
  name="$(basename "$cam" .toml)"
  [ "$name" = randomize ] && continue
  flags=()
  [ "$cam" != none ] && flags=(--camera "$cam")
  [ "$cam" = none ] && name="gymnasium's (as trained)"
  "$bin" --log warn evaluate-estimator --model "$model" --episodes "$episodes" --seed 1 \
    --plots "$work/plots" --json "$work/r.json" "${flags[@]}" > /dev/null
  python3 - "$work/r.json" "$name" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["random_action"]
# Steps-weighted mean of the squared errors of the two kinds of start.
tot = {k: 0.0 for k in ("x", "x_dot", "theta", "theta_dot")}
n = 0
for part in r:
    e = part["estimator"]
    for k in tot:
        tot[k] += e["rmse_pct"][k] ** 2 * e["steps"]
    n += e["steps"]
print(f"| {sys.argv[2]} | " + " | ".join(f"{(tot[k] / n) ** 0.5:.2f}" for k in tot) + " |")
PY
done
