#!/usr/bin/env python3
"""Writes fixtures/reference/adam.json: 20 steps of PyTorch's Adam
(torch.optim.Adam, the study's betas 0.9 and 0.999, eps 1e-8) on two float32
tensors, with the gradient fed at each step and the values after it.
kanodo's optimizer must follow them (train::tests::adam_follows_pytorch_over_
twenty_steps). Twenty steps, with gradients that change sign and size, tell
the betas apart: at step 1 Adam moves every value by the learning rate
whatever they are.

Needs only torch and numpy (scripts/reference/setup.sh installs both):

    venv/bin/python scripts/reference/make_adam.py
"""
import json
import pathlib

import numpy as np
import torch

OUT = pathlib.Path(__file__).resolve().parents[2] / "fixtures" / "reference" / "adam.json"
STEPS = 20
LR = 1e-2


def main():
    rng = np.random.default_rng(7)
    shapes = [(5,), (3,)]
    params = [torch.tensor(rng.normal(0.0, 1.0, s), dtype=torch.float32, requires_grad=True) for s in shapes]
    initial = [p.detach().tolist() for p in params]
    optimizer = torch.optim.Adam(params, lr=LR, betas=(0.9, 0.999), eps=1e-8)
    steps = []
    for step in range(STEPS):
        # Sizes from 1e-3 to 10 and changing signs; one value never gets a gradient.
        grads = [rng.normal(0.0, 1.0, s) * 10.0 ** rng.uniform(-3, 1) for s in shapes]
        grads[0][4] = 0.0
        optimizer.zero_grad()
        for p, g in zip(params, grads):
            p.grad = torch.tensor(g, dtype=torch.float32)
        optimizer.step()
        steps.append({
            "grads": [p.grad.tolist() for p in params],
            "after": [p.detach().tolist() for p in params],
        })
    OUT.write_text(json.dumps({
        "library": f"torch {torch.__version__} torch.optim.Adam",
        "learning_rate": LR,
        "betas": [0.9, 0.999],
        "eps": 1e-8,
        "initial": initial,
        "steps": steps,
    }))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
