"""The residual point-wise block used throughout BCLNet (OANet's PointCN-style ResNet block)."""

from __future__ import annotations

import torch
from torch import nn

from bclfilter.model.layers import Conv1x1, instance_batch_norm


class ResNetBlock(nn.Module):
    """``relu(left(x) + right(x))`` on ``(B, C_in, N)`` -> ``(B, C_out, N)``.

    left  = conv1x1 C_in->C_out, IN, BN, ReLU, conv1x1 C_out->C_out, IN, BN
    right = conv1x1 C_in->C_out when ``pre`` else identity.

    The official network allocates the ``right`` projection even when ``pre`` is False (it is
    then never used). We keep it so that checkpoints map one to one and the parameter count
    (4,872,694) matches; it receives no gradient.
    """

    def __init__(self, c_in: int, c_out: int, pre: bool = False):
        super().__init__()
        if not pre and c_in != c_out:
            raise ValueError(f"identity shortcut needs c_in == c_out, got {c_in} -> {c_out}")
        self.pre = pre
        self.conv1 = Conv1x1(c_in, c_out)
        self.bn1 = nn.BatchNorm1d(c_out)
        self.conv2 = Conv1x1(c_out, c_out)
        self.bn2 = nn.BatchNorm1d(c_out)
        self.shortcut = Conv1x1(c_in, c_out)
        self.official_names = {"conv1": "left.0", "bn1": "left.2", "conv2": "left.4",
                               "bn2": "left.6", "shortcut": "right.0"}
        self.impl = "fast"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fuse = self.impl == "fast"
        out = torch.relu(instance_batch_norm(self.conv1(x), self.bn1, 1e-5, fuse))
        out = instance_batch_norm(self.conv2(out), self.bn2, 1e-5, fuse)
        return torch.relu(out + (self.shortcut(x) if self.pre else x))
