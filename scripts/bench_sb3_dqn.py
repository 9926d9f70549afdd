#!/usr/bin/env python3
"""Environment steps per second of stable-baselines3's DQN on gymnasium CartPole-v1 with the
hyperparameters `cartpole train-dqn` uses, for comparison with its `steps_per_s`. A benchmark.

    python3 -m venv /tmp/sb3venv && /tmp/sb3venv/bin/pip install stable-baselines3 gymnasium
    /tmp/sb3venv/bin/python scripts/bench_sb3_dqn.py --steps 20000
"""
import argparse
import time

import gymnasium as gym
import torch
from stable_baselines3 import DQN


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    env = gym.make("CartPole-v1")
    model = DQN(
        "MlpPolicy", env, learning_rate=1e-4, gamma=0.99, batch_size=64, buffer_size=100_000,
        learning_starts=1000, train_freq=1, gradient_steps=1, target_update_interval=500,
        exploration_fraction=0.1, exploration_initial_eps=1.0, exploration_final_eps=0.02,
        max_grad_norm=10, policy_kwargs=dict(net_arch=[64, 64]), seed=0, verbose=0, device="cpu",
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    dt = time.perf_counter() - t0
    print(f"stable-baselines3 DQN, {args.threads} torch thread(s): {args.steps / dt:.0f} env-steps/s over {args.steps} steps")


if __name__ == "__main__":
    main()
