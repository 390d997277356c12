"""PyTorch CPU reference for benches/train.rs: the same residual MLP, data,
loss, optimiser and batch size; prints seconds per epoch as JSON."""
import json
import sys
import time

import numpy as np
import torch

inputs, hidden, blocks, outputs, n, epochs, batch, threads = map(int, sys.argv[1:9])
torch.set_num_threads(threads)
torch.manual_seed(0)
rng = np.random.default_rng(0)
x = torch.from_numpy(rng.standard_normal((n, inputs), dtype=np.float32))
y = torch.from_numpy(rng.random((n, outputs), dtype=np.float32))


class Net(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.inp = torch.nn.Linear(inputs, hidden)
        self.blocks = torch.nn.ModuleList([torch.nn.Sequential(torch.nn.Linear(hidden, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden)) for _ in range(blocks)])
        self.head = torch.nn.Linear(hidden, hidden)
        self.out = torch.nn.Linear(hidden, outputs)

    def forward(self, v):
        h = torch.relu(self.inp(v))
        for b in self.blocks:
            h = h + b(h)
        return self.out(torch.relu(self.head(h)))


net = Net()
opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
times = []
for e in range(epochs):
    perm = torch.from_numpy(np.random.default_rng(e).permutation(n))
    t = time.perf_counter()
    for i in range(0, n, batch):
        idx = perm[i : i + batch]
        opt.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(net(x[idx]), y[idx])
        loss.backward()
        opt.step()
    times.append(time.perf_counter() - t)
print(json.dumps({"epoch_seconds": min(times), "loss": float(loss)}))
