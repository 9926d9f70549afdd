#!/usr/bin/env python3
"""Training throughput of the paper's estimator in PyTorch, for comparison with
`cartpole train-estimator` (windows/s in its log). A benchmark, not a test.

    python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch numpy
    /tmp/torchvenv/bin/python scripts/bench_torch_estimator.py --threads 2 --batches 60
"""
import argparse
import time

import numpy as np
import torch
from torch import nn


class Estimator(nn.Module):
    def __init__(self):
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(3, 16, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(32 * 16 * 16, 128), nn.ReLU(),
        )
        self.gru = nn.GRU(129, 128, batch_first=True)
        self.head = nn.Sequential(nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 4))

    def forward(self, frames, actions):
        b, t = frames.shape[:2]
        f = self.cnn(frames.reshape(b * t, 3, 64, 64)).reshape(b, t, 128)
        h, _ = self.gru(torch.cat([f, actions.unsqueeze(-1)], -1))
        return self.head(h[:, -1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--batches", type=int, default=60)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = Estimator()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    frames = torch.tensor(rng.random((args.batch, 4, 3, 64, 64), dtype=np.float32))
    actions = torch.tensor(rng.integers(0, 2, (args.batch, 4)).astype(np.float32))
    targets = torch.tensor(rng.standard_normal((args.batch, 4)).astype(np.float32))
    for _ in range(5):  # warm-up
        loss = ((model(frames, actions) - targets) ** 2).mean()
        opt.zero_grad(); loss.backward(); opt.step()
    t0 = time.perf_counter()
    for _ in range(args.batches):
        loss = ((model(frames, actions) - targets) ** 2).mean()
        opt.zero_grad(); loss.backward(); opt.step()
    dt = time.perf_counter() - t0
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}: "
          f"{args.batches * args.batch / dt:.0f} windows/s")


if __name__ == "__main__":
    main()
