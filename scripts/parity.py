#!/usr/bin/env python3
"""PyTorch parity for ms3l's networks: builds the same two architectures in PyTorch, loads the
weights the Rust side saved as safetensors and checks its outputs on the same inputs.

usage: parity.py DIR ARCH SIZE   (DIR holds weights.safetensors and io.safetensors)
Exit status 0 when action and fc5 agree within 1e-5, 1 otherwise.
"""
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file


class NavNet(nn.Module):
    def __init__(self, arch: str, size: int):
        super().__init__()
        self.arch = arch
        self.conv1 = nn.Conv2d(3, 64, 3, padding=1)
        self.conv2 = nn.Conv2d(64, 64, 3, padding=1)
        self.conv3 = nn.Conv2d(64, 128, 3, padding=1)
        self.conv4 = nn.Conv2d(128, 128, 3, padding=1)
        flat = 128 * (size // 2) ** 2 if arch == "paper" else 128 * (size // 16) ** 2
        self.fc5 = nn.Linear(flat, 256)
        self.out = nn.Linear(256, 2)
        self.dropout = nn.Dropout(0.0 if arch == "paper" else 0.5)

    def forward(self, x):
        if self.arch == "paper":
            x = F.max_pool2d(F.relu(self.conv2(F.relu(self.conv1(x)))), 2)
            x = F.relu(self.conv4(F.relu(self.conv3(x))))
        else:
            for conv in (self.conv1, self.conv2, self.conv3, self.conv4):
                x = F.max_pool2d(F.relu(conv(x)), 2)
        fc5 = F.relu(self.fc5(torch.flatten(x, 1)))
        return torch.tanh(self.out(self.dropout(fc5))), fc5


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
