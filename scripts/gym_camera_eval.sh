#!/usr/bin/env bash
# An estimator on gymnasium-rendered episodes through drawn cameras (scripts/gym_camera_bags.py):
# for each camera, RMSE % on its evaluation bag as it is (no camera file: the estimator
# calibrates itself and learns the wall from the bag's first frames), raw (`--self-calibrate
# false --flatten-wall false`: the frames as the camera gives them), through a
# calibration from the frames alone of its 10 s calibration bag (no states: roll, row, scale,
# and x = 0 where the episodes start), and through a calibration with its measured states.
# Prints a markdown table (docs/cameras.md), then the same over the estimates whose cart was
# wholly in the camera's image (`estimate`'s `rmse_pct_in_view`; how many were not, in brackets). FLAGS go to every `estimate` as they are, e.g.
# `--filter ekf` for the EKF-filtered estimate the nodes publish by default.
# Usage: scripts/gym_camera_eval.sh MODEL_DIR BAGS_DIR [FLAGS]
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
model="$1"
bags="$2"
shift 2
bin="${CARGO_TARGET_DIR:-$repo/target}/release/cartpole"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
rmse() { python3 -c "import json,sys; r=json.load(open(sys.argv[1]))['rmse_pct']; print(' | '.join(f'{v:.2f}' for v in r))" "$1"; }
in_view() { python3 -c "import json,sys; j=json.load(open(sys.argv[1])); r=j['rmse_pct_in_view']; print(' | '.join(f'{v:.2f}' for v in r) + f' ({j[\"out_of_view\"]})')" "$1"; }
header='| camera | as it is: x | x_dot | theta | theta_dot | raw: x | x_dot | theta | theta_dot | from frames: x | x_dot | theta | theta_dot | calibrated: x | x_dot | theta | theta_dot |'
rule='|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|'
viewed=()
echo "$header"
echo "$rule"
for cam in "$bags"/cam_*; do
  name="$(basename "$cam")"
  : > "$work/$name.toml"
  "$bin" --log error calibrate --bag "$cam/calibration" --state-topic /rig/encoders --seconds 10 \
    --camera "$work/$name.toml" > /dev/null
  : > "$work/$name.frames.toml"
  "$bin" --log error calibrate --bag "$cam/calibration" --seconds 10 \
    --camera "$work/$name.frames.toml" > /dev/null
  "$bin" --log error estimate --bag "$cam/evaluation" --state-topic /rig/encoders --model "$model" "$@" \
    --json "$work/self.json" > /dev/null 2>> "$work/log"
  "$bin" --log error estimate --bag "$cam/evaluation" --state-topic /rig/encoders --model "$model" "$@" \
    --self-calibrate false --flatten-wall false --json "$work/raw.json" > /dev/null 2>> "$work/log"
  "$bin" --log error estimate --bag "$cam/evaluation" --state-topic /rig/encoders --model "$model" "$@" \
    --camera "$work/$name.frames.toml" --json "$work/frames.json" > /dev/null 2>> "$work/log"
  "$bin" --log error estimate --bag "$cam/evaluation" --state-topic /rig/encoders --model "$model" "$@" \
    --camera "$work/$name.toml" --json "$work/cal.json" > /dev/null 2>> "$work/log"
  echo "| $name | $(rmse "$work/self.json") | $(rmse "$work/raw.json") | $(rmse "$work/frames.json") | $(rmse "$work/cal.json") |"
  viewed+=("| $name | $(in_view "$work/self.json") | $(in_view "$work/raw.json") | $(in_view "$work/frames.json") | $(in_view "$work/cal.json") |")
done
echo
echo "The cart wholly in the image (estimates that were not, in brackets):"
echo
echo "$header"
echo "$rule"
printf '%s\n' "${viewed[@]}"
