#!/usr/bin/env python3
"""Forward selection of an ensemble for the agent on the EKF-filtered estimate (Caruana et al.,
"Ensemble selection from libraries of models", 2004, without replacement).

Starts from the best single agent of the pool and adds, one at a time, the agent whose addition
gives the smallest score on the validation episodes; stops when no addition lowers it. The score
is the Done-when criterion of issue 4: the largest ratio, over the four states, of the ensemble's
MAE % to the paper's full-state agent (0.53 / 3.99 / 1.60 / 3.90). Every ensemble tried is
logged as one JSON line.

    scripts/ensemble_selection.py --episodes 100 --seed 1000 --log runs/ensemble/selection.jsonl \
        models/dqn_filtered_state runs/fr5/ekf_s141/model ...

Needs `cargo build --release --example ensemble_probe`. Two evaluations run at once.
"""

import argparse
import concurrent.futures
import json
import os
import re
import subprocess

PAPER = [0.53, 3.99, 1.60, 3.90]
PROBE = "target/release/examples/ensemble_probe"


def evaluate(members, episodes, seed):
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    out = subprocess.run(
        [PROBE, str(episodes), str(seed), *members],
        capture_output=True, text=True, env=env, check=True,
    ).stdout
    m = re.search(r"MAE % ([\d.]+) / ([\d.]+) / ([\d.]+) / ([\d.]+), success ([\d.]+)", out)
    mae = [float(m.group(i)) for i in range(1, 5)]
    return {
        "members": list(members),
        "mae_pct": mae,
        "success_rate": float(m.group(5)),
        "score": max(a / p for a, p in zip(mae, PAPER)),
    }


def evaluate_all(candidates, episodes, seed, log):
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda c: evaluate(c, episodes, seed), candidates))
    with open(log, "a") as f:
        for r in results:
            f.write(json.dumps(r) + "\n")
            print(f"{r['score']:.4f} {r['mae_pct']} {r['success_rate']:.2f} {r['members']}",
                  flush=True)
    # A member set that drops an episode cannot be picked.
    return [r for r in results if r["success_rate"] == 1.0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--log", required=True)
    ap.add_argument("--max-members", type=int, default=6)
    ap.add_argument("pool", nargs="+", help="agent directories")
    a = ap.parse_args()
    os.makedirs(os.path.dirname(a.log) or ".", exist_ok=True)
    singles = evaluate_all([[p] for p in a.pool], a.episodes, a.seed, a.log)
    best = min(singles, key=lambda r: r["score"])
    print(f"start: {best['members']} score {best['score']:.4f}", flush=True)
    while len(best["members"]) < a.max_members:
        rest = [p for p in a.pool if p not in best["members"]]
        tried = evaluate_all([best["members"] + [p] for p in rest], a.episodes, a.seed, a.log)
        if not tried:
            break
        step = min(tried, key=lambda r: r["score"])
        if step["score"] >= best["score"]:
            break
        best = step
        print(f"added: {best['members'][-1]} score {best['score']:.4f}", flush=True)
    print("selected:", json.dumps(best), flush=True)


if __name__ == "__main__":
    main()
