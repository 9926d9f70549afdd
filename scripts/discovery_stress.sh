#!/usr/bin/env bash
# Three lockstep launches at once, each in its own loopback namespace: seconds from the first
# "node up" to "all nodes matched", one line per launch. Usage: scripts/discovery_stress.sh [ROUNDS]
# (needs a release build and root for the namespaces).
set -u
cd "$(dirname "$0")/.."
one() {
  launch_scripts/netns-run target/release/cartpole --log info launch --lockstep --episodes 1 --quiet 2>&1 |
    python3 scripts/discovery_times.py
}
for r in $(seq 1 "${1:-5}"); do
  one & one & one & wait
done
