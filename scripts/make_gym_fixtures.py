#!/usr/bin/env python3
"""Generates the gymnasium reference fixtures the Rust tests compare against.

Run in a scratch venv (not committed):
    python3 -m venv /tmp/gymvenv && /tmp/gymvenv/bin/pip install gymnasium pygame numpy
    /tmp/gymvenv/bin/python scripts/make_gym_fixtures.py tests/fixtures

Writes:
  trajectories.json  initial states, action sequences and every state after each step, as the
                     raw IEEE-754 bits (u64) so the comparison is exact;
  render/*.png       gymnasium's rgb_array frames for a set of states, with render/states.json;
  episode/*.png      a 16-step gymnasium episode (seeded reset, alternating pushes) as 600x400 frames,
                     with episode/episode.json (the actions and the true state of every frame).
"""
import json
import os
import struct
import sys

import gymnasium as gym
import numpy as np


def bits(v: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", float(v)))[0]


def trajectories(rng: np.random.Generator):
    env = gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    cases = []
    lows = np.array([-2.4, -3.0, -0.25, -3.5])
    for i in range(60):
        if i < 20:
            init = rng.uniform(-0.05, 0.05, size=4)
        else:
            init = rng.uniform(lows, -lows)
        n = int(rng.integers(20, 300))
        actions = rng.integers(0, 2, size=n).tolist()
        env.state = np.array(init, dtype=np.float64)
        env.steps_beyond_terminated = None
        states, terminated, rewards = [], [], []
        for a in actions:
            _, r, term, _, _ = env.step(int(a))
            states.append([bits(v) for v in env.state])
            terminated.append(bool(term))
            rewards.append(float(r))
        cases.append(
            {
                "initial_state": [bits(v) for v in init],
                "actions": actions,
                "states": states,
                "terminated": terminated,
                "rewards": rewards,
            }
        )
    return {"gymnasium": gym.__version__, "numpy": np.__version__, "cases": cases}


def save_png(path: str, frame: np.ndarray):
    import pygame

    surf = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
    pygame.image.save(surf, path)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures"
    rng = np.random.default_rng(20251214)
    with open(os.path.join(out, "trajectories.json"), "w") as f:
        json.dump(trajectories(rng), f)

    env = gym.make("CartPole-v1", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    states = [
        [0.0, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.1, 0.0],
        [-1.7, 0.0, -0.2, 0.0],
        [2.3, 0.0, 0.209, 0.0],
        [-2.39, 0.0, -0.05, 0.0],
        [0.3333, 0.0, 0.7, 0.0],
        [0.01, 0.0, -1.2, 0.0],
    ]
    states += [[float(rng.uniform(-2.4, 2.4)), 0.0, float(rng.uniform(-0.3, 0.3)), 0.0] for _ in range(9)]
    rdir = os.path.join(out, "render")
    os.makedirs(rdir, exist_ok=True)
    names = []
    for i, s in enumerate(states):
        env.state = np.array(s, dtype=np.float64)
        frame = env.render()
        assert frame.shape == (400, 600, 3), frame.shape
        name = f"state_{i:02}.png"
        save_png(os.path.join(rdir, name), frame)
        names.append({"file": name, "state": s})
    with open(os.path.join(rdir, "states.json"), "w") as f:
        json.dump({"gymnasium": gym.__version__, "frames": names}, f, indent=1)
    episode(os.path.join(out, "episode"))


def episode(out_dir: str):
    env = gym.make("CartPole-v1", render_mode="rgb_array")
    env.reset(seed=123)
    # Alternating pushes keep the pole up, so every frame is a state the estimator trained on.
    pattern = [1, 0, 0, 1, 1, 0, 1, 0, 0, 1, 0, 1, 1, 0, 0, 1]
    os.makedirs(out_dir, exist_ok=True)
    frames, actions, states = [], [], []
    for k in range(16):
        states.append([float(v) for v in env.unwrapped.state])
        name = f"frame_{k:02}.png"
        save_png(os.path.join(out_dir, name), env.render())
        frames.append(name)
        a = pattern[k]
        actions.append(a)
        _, _, terminated, _, _ = env.step(a)
        assert not terminated
    states.append([float(v) for v in env.unwrapped.state])
    with open(os.path.join(out_dir, "episode.json"), "w") as f:
        json.dump({"gymnasium": gym.__version__, "frames": frames, "actions": actions, "states": states}, f, indent=1)


if __name__ == "__main__":
    main()
