"""PyTorch CPU reference for benches/train.rs: the same residual MLP (fdls's
src/net/mlp.rs), started from fdls's own initial weights, trained on the same
data in the same batch order with the same loss and AdamW settings; prints
seconds per epoch and the last batch's loss as JSON.

argv: inputs hidden blocks outputs n epochs batch threads SHARE_DIR, where
SHARE_DIR holds x.f32, y.f32 and NAME.f32 per parameter (raw little-endian)."""
import json
import os
import sys
import time

import numpy as np
import torch

inputs, hidden, blocks, outputs, n, epochs, batch, threads = map(int, sys.argv[1:9])
share = sys.argv[9]
torch.set_num_threads(threads)


def load(name, shape):
    return torch.from_numpy(np.fromfile(os.path.join(share, name), dtype="<f4").reshape(shape))


x = load("x.f32", (n, inputs))
y = load("y.f32", (n, outputs))
layers = [("input", inputs, hidden)]
for k in range(blocks):
    layers += [(f"block{k}.fc1", hidden, hidden), (f"block{k}.fc2", hidden, hidden)]
layers += [("head", hidden, hidden), ("out", hidden, outputs)]
# fdls's order of parameters: weight then bias per layer; weights stored (in x out).
params = {}
for name, fan_in, fan_out in layers:
    params[f"{name}.weight"] = load(f"{name}.weight.f32", (fan_in, fan_out)).requires_grad_()
    params[f"{name}.bias"] = load(f"{name}.bias.f32", (1, fan_out)).requires_grad_()


def lin(v, name):
    return torch.addmm(params[f"{name}.bias"], v, params[f"{name}.weight"])


def forward(v):
    h = torch.relu(lin(v, "input"))
    for k in range(blocks):
        h = h + lin(torch.relu(lin(h, f"block{k}.fc1")), f"block{k}.fc2")
    return lin(torch.relu(lin(h, "head")), "out")


opt = torch.optim.AdamW(list(params.values()), lr=1e-3, betas=(0.9, 0.999), eps=1e-8, weight_decay=1e-4)
times = []
for e in range(epochs):
    t = time.perf_counter()
    for i in range(0, n, batch):
        opt.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(forward(x[i : i + batch]), y[i : i + batch])
        loss.backward()
        opt.step()
    times.append(time.perf_counter() - t)
print(json.dumps({"epoch_seconds": min(times), "loss": float(loss)}))
