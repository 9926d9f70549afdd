#!/usr/bin/env bash
# How the shipped agent on the EKF-filtered estimate is picked: train one DQN per seed (two at a
# time, one thread each: two trainings with rayon's default pools oversubscribe 2 cores and run
# ~4x slower), re-validate each run's best checkpoints (KEEP of them, default 3: the best of ~60
# 10-episode scores is flattered by its luck) on 30 held-out episodes (seed 1000), and print them
# ordered by the worst ratio of MAE % to the paper's full-state agent. The test episodes (seed 0)
# are not touched: evaluate the chosen one once, after the choice.
# Usage: scripts/train_filtered_agents.sh OUT_DIR SEED [SEED ...]   (needs a release build)
# Extra train-dqn flags: TRAIN_FLAGS="--reward-position 0.2" scripts/train_filtered_agents.sh ...
# Validation every EVAL_EVERY steps (default 5000), keeping the best KEEP checkpoints (default 3).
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
    --seed "$seed" --total-steps 300000 --eval-every "${EVAL_EVERY:-5000}" --eval-keep "${KEEP:-3}" \
    --run-dir "$out/ekf_s$seed" --quiet \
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

# Candidates are named SEED (the run's best) or SEED_K (its K-th best, `model_K/`).
candidates=()
for seed in "${seeds[@]}"; do
  for model in "$out/ekf_s$seed"/model "$out/ekf_s$seed"/model_*; do
    [ -d "$model" ] || continue
    name="$seed${model##*/model}"
    candidates+=("$name")
    "$bin" --log warn evaluate --episodes 30 --seed 1000 --filter ekf --no-filtered-agent \
      --estimated-state-agent "$model" "${estimator[@]}" --plots "$out/validation_plots_$name" \
      --json "$out/validation_$name.json" >/dev/null
  done
done

python3 - "$out" "${candidates[@]}" <<'PY'
import json, os, sys
out, names = sys.argv[1], sys.argv[2:]
keys = ["x", "x_dot", "theta", "theta_dot"]
rows = []
for s in names:
    r = json.load(open(os.path.join(out, f"validation_{s}.json")))
    a, paper = r["agents"]["estimated_state"], r["paper"]["agents"]["full_state"]["mae_pct"]
    worst = max(a["mae_pct"][k] / paper[k] for k in keys)
    rows.append((-a["success_rate"], worst, s, a))
rows.sort(key=lambda t: (t[0], t[1]))
print("validation: 30 episodes, seed 1000 (balance first, then the worst MAE ratio)")
print(f"{'model':>7} {'balanced':>9} {'worst ratio':>12}   MAE % x / x_dot / theta / theta_dot")
for _, worst, s, a in rows:
    m = " / ".join(f"{a['mae_pct'][k]:.2f}" for k in keys)
    print(f"{s:>7} {100 * a['success_rate']:>8.1f}% {worst:>12.2f}   {m}")
seed, _, k = rows[0][2].partition("_")
print(f"best: {out}/ekf_s{seed}/model{'_' + k if k else ''}")
PY
