#!/usr/bin/env python3
"""The PyTorch-eager side of `ms3l bench inference|training`: the same network with the same weights,
inputs, thread count and iteration count as the Rust side, timed per iteration.

usage: bench_torch.py --what inference|training --arch A --input S --batch B --threads T
                      --iters N --warmup W --weights FILE --io FILE --device cpu|cuda
                      [--lr LR --weight-decay WD --forward-weight F]
Prints one JSON object: {"times_ms": [...]}.
"""
import argparse
import json
import os
import sys
import time

import torch
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ms3l_nets import NavNet, nav_loss  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--what", choices=["inference", "training"], required=True)
    p.add_argument("--arch", required=True)
    p.add_argument("--input", type=int, required=True)
    p.add_argument("--batch", type=int, required=True)
    p.add_argument("--threads", type=int, required=True)
    p.add_argument("--iters", type=int, required=True)
    p.add_argument("--warmup", type=int, required=True)
    p.add_argument("--weights", required=True)
    p.add_argument("--io", required=True)
    p.add_argument("--device", default="cpu")
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument("--forward-weight", type=float, default=0.0)
    a = p.parse_args()

    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    net = NavNet(a.arch, a.input)
    net.load_state_dict(load_file(a.weights), strict=True)
    net.to(dev)
    io = load_file(a.io)
    x, y = io["input"].to(dev), io["target"].to(dev)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

    if a.what == "inference":
        net.eval()

        def step():
            with torch.no_grad():
                net(x)
    else:
        net.train()
        opt = torch.optim.Adam(net.parameters(), lr=a.lr, weight_decay=a.weight_decay)

        def step():
            opt.zero_grad()
            loss = nav_loss(net(x)[0], y, a.forward_weight)
            loss.backward()
            opt.step()

    for _ in range(a.warmup):
        step()
    sync()
    times = []
    for _ in range(a.iters):
        t = time.perf_counter()
        step()
        sync()
        times.append((time.perf_counter() - t) * 1e3)
    print(json.dumps({"times_ms": times}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
