"""PyTorch CPU reference for the forward pass in benches/train.rs: the seven
region networks of a trained fdls model, read from its model.safetensors
(parsed here, so no safetensors package is needed), run on the same inputs.
Prints the best of several timings and the outputs' largest difference from
fdls's as JSON.

argv: model.safetensors, a JSON file naming each region's inputs and fdls's
outputs (raw little-endian f32 files), threads, repeats."""
import json
import struct
import sys
import time

import numpy as np
import torch

weights_path, job_path, threads, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
torch.set_num_threads(threads)


def read_safetensors(path):
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        a, b = meta["data_offsets"]
        out[name] = torch.from_numpy(np.frombuffer(raw[8 + n + a : 8 + n + b], dtype="<f4").reshape(meta["shape"]).copy())
    return out


def read_f32(path, shape):
    return torch.from_numpy(np.fromfile(path, dtype="<f4").reshape(shape))


def forward(w, p, x, z, blocks):
    # fdls's residual MLP (src/net/mlp.rs), weights stored (in x out).
    lin = lambda v, k: v @ w[f"{p}.{k}.weight"] + w[f"{p}.{k}.bias"]
    h = torch.relu(lin(x, "input"))
    for k in range(blocks):
        h = h + lin(torch.relu(lin(h, f"block{k}.fc1")), f"block{k}.fc2")
    c = torch.cat([h, z], 1) if z is not None else h
    return lin(torch.relu(lin(c, "head")), "out").clamp(0.0, 1.0)


w = read_safetensors(weights_path)
job = json.load(open(job_path))
regions = []
for r in job["regions"]:
    x = read_f32(r["x"], (job["frames"], r["inputs"]))
    z = read_f32(job["jaw"], (job["frames"], job["jaw_inputs"])) if r["jaw_conditioned"] else None
    ours = read_f32(r["y"], (job["frames"], r["outputs"]))
    regions.append((r["name"], x, z, ours))
best = float("inf")
with torch.inference_mode():
    for _ in range(repeats):
        t = time.perf_counter()
        ys = [forward(w, name, x, z, job["blocks"]) for name, x, z, _ in regions]
        best = min(best, time.perf_counter() - t)
diff = max(float((y - ours).abs().max()) for y, (_, _, _, ours) in zip(ys, regions))
print(json.dumps({"seconds": best, "max_abs_diff": diff}))
