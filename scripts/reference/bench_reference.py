#!/usr/bin/env python3
"""Seconds per training epoch of the reference implementations, printed as
JSON for `kanodo bench`: the PyTorch MLP of the study and pykan's KAN in its
fastest configuration (save_act=False, symbolic_enabled=False), Adam + MSE
on random data of the given size, median of --epochs after one warm-up.

    venv/bin/python scripts/reference/bench_reference.py --rows 18629 --batch-sizes 64 256
"""
import argparse
import json
import statistics
import time

import torch
from torch import nn

from kan import KAN


def mlp(features):
    layers, width = [], features
    for h in (256, 128, 64):
        layers += [nn.Linear(width, h), nn.BatchNorm1d(h), nn.ReLU(), nn.Dropout(0.1)]
        width = h
    return nn.Sequential(*layers, nn.Linear(width, 3))


def kan(features):
    model = KAN(width=[features, 7, 5, 3], grid=5, k=3, seed=42, auto_save=False, symbolic_enabled=False)
    model.save_act = False
    return model


def epoch_seconds(model, lr, x, y, batch_size, epochs):
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    loss_fn = nn.MSELoss()
    model.train()
    times = []
    for _ in range(epochs + 1):
        order = torch.randperm(x.shape[0])
        start = time.perf_counter()
        for i in range(0, x.shape[0], batch_size):
            idx = order[i : i + batch_size]
            if len(idx) < 2:
                continue
            opt.zero_grad()
            loss = loss_fn(model(x[idx]), y[idx])
            loss.backward()
            opt.step()
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--rows", type=int, default=18629)
    parser.add_argument("--features", type=int, default=60)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[64, 256])
    args = parser.parse_args()
    gen = torch.Generator().manual_seed(7)
    x = torch.rand(args.rows, args.features, generator=gen) * 4 - 2
    y = torch.rand(args.rows, 3, generator=gen) * 2 - 1
    rows = []
    for name, build, lr in (("mlp", mlp, 1e-3), ("kan", kan, 5e-4)):
        for batch_size in args.batch_sizes:
            torch.manual_seed(42)
            seconds = epoch_seconds(build(args.features), lr, x, y, batch_size, args.epochs)
            rows.append({"name": name, "batch_size": batch_size, "epoch_seconds": seconds})
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
