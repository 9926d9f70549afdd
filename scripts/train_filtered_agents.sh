#!/usr/bin/env bash
# How the shipped agent on the EKF-filtered estimate is picked: train one DQN per seed (two at a
# time, one thread each: two trainings with rayon's default pools oversubscribe 2 cores and run
# ~4x slower), re-validate each run's best checkpoint on 30 held-out episodes (seed 1000), and
# print them ordered by the worst ratio of MAE % to the paper's full-state agent. The test
# episodes (seed 0) are not touched: evaluate the chosen one once, after the choice.
# Usage: scripts/train_filtered_agents.sh OUT_DIR SEED [SEED ...]   (needs a release build)
# Extra train-dqn flags: TRAIN_FLAGS="--total-steps 100000" scripts/train_filtered_agents.sh ...
# A candidate estimator (with its filter.json beside it) for training and validation alike:
# ESTIMATOR=runs/candidate scripts/train_filtered_agents.sh ...
set -euo pipefail
out="${1:?usage: $0 OUT_DIR SEED [SEED ...]}"
shift
[ "$#" -ge 1 ] || { echo "usage: $0 OUT_DIR SEED [SEED ...]" >&2; exit 2; }
bin="${CARTPOLE_BIN:-$(dirname "$0")/../target/release/cartpole}"
estimator=(--estimator "${ESTIMATOR:-models/estimator}")
mkdir -p "$out"

train() {
  local seed="$1"
  # shellcheck disable=SC2086
  RAYON_NUM_THREADS=1 "$bin" --log warn train-dqn --observation estimated --filter ekf \
    --seed "$seed" --total-steps 300000 --eval-every 5000 --run-dir "$out/ekf_s$seed" --quiet \
    "${estimator[@]}" ${TRAIN_FLAGS:-} >"$out/ekf_s$seed.log" 2>&1
  echo "trained seed $seed"
}

# Two lanes over the seeds.
seeds=("$@")
lane() {
  local i
  for ((i = $1; i < ${#seeds[@]}; i += 2)); do train "${seeds[$i]}"; done
}
lane 0 &
lane 1 &
wait

for seed in "${seeds[@]}"; do
  "$bin" --log warn evaluate --episodes 30 --seed 1000 --filter ekf --no-filtered-agent \
    --estimated-state-agent "$out/ekf_s$seed/model" "${estimator[@]}" --plots "$out/validation_plots_s$seed" \
    --json "$out/validation_s$seed.json" >/dev/null
done

python3 - "$out" "${seeds[@]}" <<'PY'
import json, os, sys
out, seeds = sys.argv[1], sys.argv[2:]
keys = ["x", "x_dot", "theta", "theta_dot"]
rows = []
for s in seeds:
    r = json.load(open(os.path.join(out, f"validation_s{s}.json")))
    a, paper = r["agents"]["estimated_state"], r["paper"]["agents"]["full_state"]["mae_pct"]
    worst = max(a["mae_pct"][k] / paper[k] for k in keys)
    rows.append((-a["success_rate"], worst, s, a))
rows.sort(key=lambda t: (t[0], t[1]))
print("validation: 30 episodes, seed 1000 (balance first, then the worst MAE ratio)")
print(f"{'seed':>5} {'balanced':>9} {'worst ratio':>12}   MAE % x / x_dot / theta / theta_dot")
for _, worst, s, a in rows:
    m = " / ".join(f"{a['mae_pct'][k]:.2f}" for k in keys)
    print(f"{s:>5} {100 * a['success_rate']:>8.1f}% {worst:>12.2f}   {m}")
print(f"best: {out}/ekf_s{rows[0][2]}/model")
PY
