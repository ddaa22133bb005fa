"""Grouped graph convolution (the paper's "annular convolution") and its k-NN graph.

For every point i, take its k nearest neighbours in the current feature space (the point
itself first), in distance order. The edge feature of neighbour j is ``[f_i, f_i - f_j]``. The
k neighbours form ``groups`` consecutive groups of ``s = k // groups``; a (1 x s) convolution
with stride s turns each group into one vector, then a (1 x groups) convolution aggregates the
groups. Both convolutions are followed by BatchNorm and ReLU.
"""

from __future__ import annotations

import torch
from torch import nn


def knn_indices(features: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the k nearest neighbours of every point (itself included), nearest first.

    Distances are squared Euclidean, written as ``-|x_j|^2 + 2 x_i.x_j - |x_i|^2`` like the
    official network so that near-ties resolve the same way.

    Args:
        features: ``(B, C, N)``.
        k: neighbours per point, ``k <= N``.
    Returns:
        ``(B, N, k)`` int64 indices into the N points.
    """
    inner = -2 * torch.matmul(features.transpose(2, 1), features)   # (B, N, N)
    sq = torch.sum(features ** 2, dim=1, keepdim=True)              # (B, 1, N)
    neg_dist = -sq - inner - sq.transpose(2, 1)                      # (B, N, N)
    return neg_dist.topk(k=k, dim=-1)[1]


def edge_features(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """The edge tensor ``[f_i, f_i - f_j]`` of a k-NN graph.

    Args:
        features: ``(B, C, N)``.
        idx: ``(B, N, k)`` neighbour indices.
    Returns:
        ``(B, 2C, N, k)``.
    """
    b, c, n = features.shape
    k = idx.shape[-1]
    f = features.transpose(1, 2)                                     # (B, N, C)
    neigh = torch.gather(f, 1, idx.reshape(b, n * k, 1).expand(b, n * k, c)).view(b, n, k, c)
    centre = f.unsqueeze(2).expand(b, n, k, c)
    return torch.cat([centre, centre - neigh], dim=3).permute(0, 3, 1, 2)


class GroupedGraphConv(nn.Module):
    """Annular convolution on the k-NN graph of its own input.

    Args:
        channels: C (input and output).
        k: neighbours per point.
        groups: number of neighbour groups (``k`` must be a multiple).

    Input ``(B, C, N)``, output ``(B, C, N)``.
    """

    def __init__(self, channels: int, k: int, groups: int):
        super().__init__()
        if k % groups:
            raise ValueError(f"k={k} must be a multiple of groups={groups}")
        self.k = k
        self.groups = groups
        size = k // groups
        self.group_conv = nn.Conv2d(2 * channels, channels, (1, size), stride=(1, size))
        self.group_bn = nn.BatchNorm2d(channels)
        self.aggregate_conv = nn.Conv2d(channels, channels, (1, groups))
        self.aggregate_bn = nn.BatchNorm2d(channels)
        self.official_names = {"group_conv": "conv.0", "group_bn": "conv.1",
                               "aggregate_conv": "conv.3", "aggregate_bn": "conv.4"}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idx = knn_indices(x, self.k)
        edges = edge_features(x, idx)                                # (B, 2C, N, k)
        out = torch.relu(self.group_bn(self.group_conv(edges)))     # (B, C, N, groups)
        out = torch.relu(self.aggregate_bn(self.aggregate_conv(out)))  # (B, C, N, 1)
        return out.squeeze(3)
