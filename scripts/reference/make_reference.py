#!/usr/bin/env python3
"""Writes fixtures/reference/{kan,mlp}.json: the study's two models built by
the reference libraries (pykan 0.2 and PyTorch), with fixed weights and
inputs, their forward outputs, and the gradients of an MSE loss with respect
to every trainable tensor and to the input. kanodo's Rust models must
reproduce them to 1e-5 relative (tests/reference_fixture.rs).

Everything runs in float64 so the comparison measures the implementation,
not rounding. Run with the Python from setup.sh:

    venv/bin/python scripts/reference/make_reference.py
"""
import json
import pathlib

import numpy as np
import torch
from torch import nn

torch.set_default_dtype(torch.float64)
from kan import KAN  # noqa: E402  (after the dtype, so pykan builds float64 tensors)

OUT = pathlib.Path(__file__).resolve().parents[2] / "fixtures" / "reference"
BATCH = 16


def tensor(name, t):
    t = t.detach().to(torch.float64)
    return {"name": name, "shape": list(t.shape), "data": t.reshape(-1).tolist()}


def write(name, payload):
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    path.write_text(json.dumps(payload))
    print("wrote", path)


def kan_fixture(rng):
    # KAN() re-seeds torch, numpy and random globally: data come from `rng`.
    model = KAN(width=[60, 7, 5, 3], grid=5, k=3, seed=42, auto_save=False, symbolic_enabled=False)
    model.save_act = False
    # Fixed, larger-than-initial weights so every term matters in the check.
    with torch.no_grad():
        for layer in model.act_fun:
            layer.coef += torch.from_numpy(rng.normal(0.0, 0.5, tuple(layer.coef.shape)))
            layer.scale_base += torch.from_numpy(rng.normal(0.0, 0.3, tuple(layer.scale_base.shape)))
            layer.scale_sp *= torch.from_numpy(rng.uniform(0.5, 1.5, tuple(layer.scale_sp.shape)))
    # Inputs beyond the grid's +-2.2 too, where only the silu branch remains.
    x = torch.from_numpy(rng.uniform(-2.6, 2.6, (BATCH, 60))).requires_grad_(True)
    target = torch.from_numpy(rng.normal(0.0, 1.0, (BATCH, 3)))
    out = model(x)
    loss = nn.functional.mse_loss(out, target)
    loss.backward()
    state, grads = [], []
    for l, layer in enumerate(model.act_fun):
        state.append(tensor(f"act_fun.{l}.grid", layer.grid))
        for field in ("coef", "scale_base", "scale_sp"):
            p = getattr(layer, field)
            state.append(tensor(f"act_fun.{l}.{field}", p))
            grads.append(tensor(f"act_fun.{l}.{field}", p.grad))
    return {
        "library": f"pykan KAN(width=[60,7,5,3], grid=5, k=3, seed=42), torch {torch.__version__}",
        "tensors": state,
        "input": tensor("input", x),
        "target": tensor("target", target),
        "output": tensor("output", out),
        "loss": loss.item(),
        "parameter_grads": grads,
        "input_grad": tensor("input_grad", x.grad),
        "parameter_count": sum(p.numel() for p in model.parameters()),
    }


class Mlp(nn.Module):
    def __init__(self):
        super().__init__()
        layers, width = [], 60
        for h in (256, 128, 64):
            layers += [nn.Linear(width, h), nn.BatchNorm1d(h), nn.ReLU(), nn.Dropout(0.1)]
            width = h
        layers.append(nn.Linear(width, 3))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


def mlp_fixture(rng):
    torch.manual_seed(42)
    model = Mlp()
    with torch.no_grad():
        for m in model.net:
            if isinstance(m, nn.BatchNorm1d):
                m.weight.copy_(torch.from_numpy(rng.uniform(0.5, 1.5, m.weight.shape)))
                m.bias.copy_(torch.from_numpy(rng.normal(0.0, 0.2, m.bias.shape)))
                m.running_mean.copy_(torch.from_numpy(rng.normal(0.0, 0.1, m.running_mean.shape)))
                m.running_var.copy_(torch.from_numpy(rng.uniform(0.5, 1.5, m.running_var.shape)))
    initial_state = [tensor(k, v) for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")]
    # Record the dropout factors PyTorch draws (0 or 1/(1-p)); where the
    # input is 0 the factor does not matter, and 1/(1-p) is stored.
    masks = []

    def record(module, inputs, output):
        x = inputs[0]
        keep = torch.where(x != 0, (output / torch.where(x != 0, x, 1.0) * (1 - module.p)).round(), 1.0)
        masks.append(tensor(f"dropout.{len(masks)}", keep / (1 - module.p)))

    hooks = [m.register_forward_hook(record) for m in model.net if isinstance(m, nn.Dropout)]
    x = torch.from_numpy(rng.normal(0.0, 1.0, (BATCH, 60))).requires_grad_(True)
    target = torch.from_numpy(rng.normal(0.0, 1.0, (BATCH, 3)))
    model.train()
    out = model(x)
    loss = nn.functional.mse_loss(out, target)
    loss.backward()
    for h in hooks:
        h.remove()
    grads = [tensor(name, p.grad) for name, p in model.named_parameters()]
    model.eval()
    with torch.no_grad():
        eval_out = model(x)
    return {
        "library": f"torch {torch.__version__} nn.Sequential MLP 60-256-128-64-3",
        "tensors": initial_state,
        "dropout_masks": masks,
        "input": tensor("input", x),
        "target": tensor("target", target),
        "output": tensor("output", out),
        "loss": loss.item(),
        "parameter_grads": grads,
        "input_grad": tensor("input_grad", x.grad),
        "eval_output_after_train_forward": tensor("eval_output", eval_out),
        "parameter_count": sum(p.numel() for p in model.parameters() if p.requires_grad),
    }


if __name__ == "__main__":
    write("kan", kan_fixture(np.random.default_rng(2024)))
    write("mlp", mlp_fixture(np.random.default_rng(2025)))
