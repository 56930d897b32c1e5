"""The ms3l networks in PyTorch, parameter for parameter as `learn/src/nets.rs` builds them.

Used by `parity.py` (outputs equal to the Rust forward) and `bench_torch.py` (the eager baseline of
`ms3l bench inference|training`).
"""
import torch
import torch.nn as nn
import torch.nn.functional as F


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
        # Channels innermost, as the Rust net stores its input: the faster layout for CPU convolutions.
        x = x.contiguous(memory_format=torch.channels_last)
        if self.arch == "paper":
            x = F.max_pool2d(F.relu(self.conv2(F.relu(self.conv1(x)))), 2)
            x = F.relu(self.conv4(F.relu(self.conv3(x))))
        else:
            for conv in (self.conv1, self.conv2, self.conv3, self.conv4):
                x = F.max_pool2d(F.relu(conv(x)), 2)
        fc5 = F.relu(self.fc5(torch.flatten(x, 1)))
        return torch.tanh(self.out(self.dropout(fc5))), fc5


def nav_loss(pred, target, forward_weight: float):
    """Imitation MSE, plus forward_weight * MSE(v, 1) (the code preset)."""
    mse = F.mse_loss(pred, target)
    if forward_weight == 0.0:
        return mse
    return mse + forward_weight * ((pred[:, 0] - 1.0) ** 2).mean()
