#!/usr/bin/env python3
"""The PyTorch side of `learn/examples/paper_ops.rs`: the same forward, whole and op by op, on the
weights and input that example wrote, with the minor page faults per forward.

usage: paper_ops.py DIR   (DIR holds weights.safetensors, input.safetensors, arch)
Run it with the same malloc settings as the Rust side, e.g.
  MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=18446744073709551615 python paper_ops.py DIR
"""
import os
import resource
import sys
import time

import torch
import torch.nn.functional as F
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ms3l_nets import NavNet  # noqa: E402


def faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def main() -> int:
    d = sys.argv[1]
    arch = open(os.path.join(d, "arch")).read().strip()
    torch.set_num_threads(2)
    net = NavNet(arch, 128)
    net.load_state_dict(load_file(os.path.join(d, "weights.safetensors")), strict=True)
    net.eval()
    x = load_file(os.path.join(d, "input.safetensors"))["input"]
    p = dict(net.named_parameters())
    iters = 8
    with torch.no_grad():
        for _ in range(2):
            net(x)
        for i in range(iters):
            f, t = faults(), time.perf_counter()
            net(x)
            print(f"forward {i}: {(time.perf_counter() - t) * 1e3:7.1f} ms, {faults() - f:6} minor faults")
        names, total = [], []
        for _ in range(iters):
            k, lap = 0, time.perf_counter()

            def mark(name):
                nonlocal k, lap
                if len(names) == k:
                    names.append(name)
                    total.append(0.0)
                total[k] += (time.perf_counter() - lap) * 1e3
                k += 1
                lap = time.perf_counter()

            y = x
            for i in range(1, 5):
                y = F.conv2d(y, p[f"conv{i}.weight"], p[f"conv{i}.bias"], padding=1)
                mark(f"conv{i}")
                y = F.relu(y)
                mark(f"relu{i}")
                if arch == "code" or i == 2:
                    y = F.max_pool2d(y, 2)
                    mark(f"pool{i}")
            y = torch.flatten(y, 1)
            mark("flatten")
            y = F.linear(y, p["fc5.weight"], p["fc5.bias"])
            mark("fc5")
            y = F.relu(y)
            mark("relu5")
            y = F.linear(y, p["out.weight"], p["out.bias"])
            mark("out")
            torch.tanh(y)
            mark("tanh")
    for n, t in zip(names, total):
        print(f"{n:>8} {t / iters:8.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
