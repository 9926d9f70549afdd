#!/usr/bin/env bash
# Figures of recording and replay at 600x400 and 30 Hz (docs/benchmarks.md): the recorder's CPU
# and MB per minute with raw and with JPEG frames, replay speed at --rate 0 into the estimator
# and controller, and the estimate's accuracy on JPEG frames (quality 90, 75, 50) against raw.
# Run it on an idle machine: scripts/bench_bags.sh [SECONDS] (default 30). It opens DDS, so it
# runs itself inside launch_scripts/netns-run. Needs target/release/cartpole.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
if [ "${CARTPOLE_IN_NETNS:-}" != 1 ]; then
  exec "$repo/launch_scripts/netns-run" "$0" "$@"
fi
secs="${1:-30}"
bin="$repo/target/release/cartpole"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$repo"

record() { # NAME LAUNCH-FLAGS...: the recorder as its own process beside a 30 Hz launch
  local name="$1"; shift
  /usr/bin/time -f "%U %S %e" -o "$work/$name.time" \
    "$bin" --log warn record --out "$work/$name.mcap" --duration "$secs" > "$work/$name.rec.json" &
  local rec=$!
  sleep 1
  timeout -s INT "$((secs + 8))" "$bin" --log warn launch --episodes 0 --quiet "$@" > /dev/null || true
  wait "$rec"
  python3 - "$name" "$work" "$secs" <<'PY'
import json, sys
name, work, secs = sys.argv[1], sys.argv[2], float(sys.argv[3])
u, s, e = map(float, open(f"{work}/{name}.time").read().split()[-3:])
rec = json.load(open(f"{work}/{name}.rec.json"))
print(json.dumps({"recording": name, "cpu_pct_of_one_core": 100 * (u + s) / e, "seconds": rec["seconds"],
                  "messages": rec["messages"], "mb": rec["file_bytes"] / 1e6,
                  "mb_per_minute": rec["file_bytes"] / 1e6 / (rec["seconds"] / 60)}))
PY
}

record raw
record jpeg90 --image-transport compressed --jpeg-quality 90

# Replay the raw recording as fast as the estimator keeps up.
"$bin" --log warn node estimator --image-reliability reliable > "$work/est.json" &
est=$!
"$bin" --log warn node controller --max-state-age-ms 0 > "$work/ctl.json" &
ctl=$!
"$bin" --log warn node replay --bag "$work/raw.mcap" --rate 0 > "$work/replay.json"
kill -INT "$est" "$ctl"; wait "$est" "$ctl" || true
python3 - "$work" <<'PY'
import json, sys
r = json.load(open(f"{sys.argv[1]}/replay.json"))
e = json.load(open(f"{sys.argv[1]}/est.json"))
print(json.dumps({"replay_rate0_frames_per_s": r["frames_per_s"], "frames": r["frames"],
                  "estimates": e["states_published"], "timeouts": r["estimates_timed_out"]}))
PY

# Accuracy on JPEG frames: the default loop in lockstep, 3 episodes, 600x400.
for q in raw 90 75 50; do
  flags=()
  [ "$q" != raw ] && flags=(--image-transport compressed --jpeg-quality "$q")
  "$bin" --log warn launch --lockstep --episodes 3 --quiet --json "$work/acc_$q.json" "${flags[@]}" > /dev/null
  python3 - "$work/acc_$q.json" "$q" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
print(json.dumps({"frames": sys.argv[2], "estimate_rmse_pct": [round(v, 2) for v in r["estimate_rmse_pct"]],
                  "tracking_mae_pct": [round(v, 2) for v in r["tracking_mae_pct"]],
                  "balanced": r["episodes_balanced_to_500"], "steps_per_s": round(r["steps_per_s"])}))
PY
done
