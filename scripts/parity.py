#!/usr/bin/env python3
"""PyTorch parity for ms3l's networks: builds the same two architectures in PyTorch, loads the
weights the Rust side saved as safetensors and checks its outputs on the same inputs.

usage: parity.py DIR ARCH SIZE   (DIR holds weights.safetensors and io.safetensors)
Exit status 0 when action and fc5 agree within 1e-5, 1 otherwise.
"""
import os
import sys

import torch
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ms3l_nets import NavNet  # noqa: E402


def main() -> int:
    folder, arch, size = sys.argv[1], sys.argv[2], int(sys.argv[3])
    net = NavNet(arch, size)
    net.load_state_dict(load_file(f"{folder}/weights.safetensors"), strict=True)
    net.eval()
    io = load_file(f"{folder}/io.safetensors")
    with torch.no_grad():
        action, fc5 = net(io["input"])
    err = max((action - io["action"]).abs().max().item(), (fc5 - io["fc5"]).abs().max().item())
    print(f"parity {arch} {size}x{size}: max |torch - rust| = {err:.3e}")
    return 0 if err <= 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
