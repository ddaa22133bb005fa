"""Small building pieces shared by the BCLNet blocks.

Layout convention for the whole model package: features are ``(B, C, N)`` (batch, channels,
correspondences); a "pointwise conv" is ``nn.Conv1d(c_in, c_out, 1)``, the same per-point
linear layer the official code writes as a 1x1 ``Conv2d`` on ``(B, C, N, 1)``.

Each module may carry ``official_names``: a dict from its child (or parameter) names to the
names the official implementation uses at that place. ``""`` means the child is a grouping of
ours with no counterpart (its children sit directly under the parent in the official layout).
``bclfilter.model.official_layout`` walks these to map state dicts.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def instance_norm(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """InstanceNorm without affine parameters: normalise each channel over the N points.

    Args:
        x: ``(B, C, N)``.
    Returns:
        ``(B, C, N)``.
    """
    return F.instance_norm(x, eps=eps)


def layer_norm_channels(x: torch.Tensor, norm: nn.LayerNorm) -> torch.Tensor:
    """LayerNorm over the C channels of each point. ``x``: ``(B, C, N)`` -> ``(B, C, N)``."""
    return norm(x.transpose(1, 2)).transpose(1, 2)


class PointwiseBlock(nn.Module):
    """conv1x1 -> [InstanceNorm] -> BatchNorm -> ReLU on ``(B, C_in, N)`` -> ``(B, C_out, N)``.

    Args:
        c_in, c_out: channels.
        instance_norm_eps: if given, an InstanceNorm (no affine) with this eps sits between the
            convolution and the BatchNorm, as in BCMA's query/key/value filters.
    """

    def __init__(self, c_in: int, c_out: int, instance_norm_eps: float | None = None):
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, 1)
        self.bn = nn.BatchNorm1d(c_out)
        self.instance_norm_eps = instance_norm_eps
        # Official: Sequential(Conv, [IN,] BN, ReLU).
        self.official_names = {"conv": "0", "bn": "2" if instance_norm_eps is not None else "1"}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.instance_norm_eps is not None:
            x = instance_norm(x, self.instance_norm_eps)
        return torch.relu(self.bn(x))
