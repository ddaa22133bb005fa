"""Order-Aware block (OANet's differentiable pooling, filtering and unpooling): the local,
cluster-level consensus branch."""

from __future__ import annotations

import torch
from torch import nn

from bclfilter.model.layers import Conv1x1, instance_batch_norm


class DiffPool(nn.Module):
    """Soft-assign N points to M clusters. ``(B, C, N)`` -> ``(B, C, M)``.

    ``S = softmax_over_points(conv1x1(relu(BN(IN(x)))))``, out = ``x S^T``.
    """

    def __init__(self, channels: int, clusters: int):
        super().__init__()
        self.bn = nn.BatchNorm1d(channels)
        self.conv = Conv1x1(channels, clusters)
        self.official_names = {"bn": "conv.1", "conv": "conv.3"}
        self.impl = "fast"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fuse = self.impl == "fast"
        s = torch.softmax(self.conv(torch.relu(instance_batch_norm(x, self.bn, 1e-3, fuse))), dim=2)
        return torch.matmul(x, s.transpose(1, 2))


class DiffUnpool(nn.Module):
    """Distribute M cluster features back to N points.

    ``S = softmax_over_clusters(conv1x1(relu(BN(IN(x_up)))))`` ``(B, M, N)``; out =
    ``x_down S``. Inputs ``x_up (B, C, N)``, ``x_down (B, C, M)``; output ``(B, C, N)``.
    """

    def __init__(self, channels: int, clusters: int):
        super().__init__()
        self.bn = nn.BatchNorm1d(channels)
        self.conv = Conv1x1(channels, clusters)
        self.official_names = {"bn": "conv.1", "conv": "conv.3"}
        self.impl = "fast"

    def forward(self, x_up: torch.Tensor, x_down: torch.Tensor) -> torch.Tensor:
        s = torch.softmax(self.conv(torch.relu(instance_batch_norm(x_up, self.bn, 1e-3,
                                                            self.impl == "fast"))), dim=1)
        return torch.matmul(x_down, s)


class OAFilter(nn.Module):
    """Order-Aware filter on cluster features: spatial then cluster-wise mixing, residual.

    ``a = conv1x1(relu(BN(IN(x))))``; transposed so clusters are channels,
    ``a = a + conv1x1(relu(BN_M(a)))``; transposed back; out = ``conv1x1(relu(BN(IN(a)))) + x``.
    ``(B, C, M)`` -> ``(B, C, M)``.
    """

    def __init__(self, channels: int, clusters: int):
        super().__init__()
        self.bn1 = nn.BatchNorm1d(channels)
        self.conv1 = Conv1x1(channels, channels)
        self.cluster_bn = nn.BatchNorm1d(clusters)
        self.cluster_conv = Conv1x1(clusters, clusters)
        self.bn3 = nn.BatchNorm1d(channels)
        self.conv3 = Conv1x1(channels, channels)
        self.official_names = {"bn1": "conv1.1", "conv1": "conv1.3", "cluster_bn": "conv2.0",
                               "cluster_conv": "conv2.2", "bn3": "conv3.2", "conv3": "conv3.4"}
        self.impl = "fast"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fuse = self.impl == "fast"
        a = self.conv1(torch.relu(instance_batch_norm(x, self.bn1, 1e-3, fuse))).transpose(1, 2)
        a = a + self.cluster_conv(torch.relu(self.cluster_bn(a)))
        a = a.transpose(1, 2)                                                         # (B,C,M)
        return self.conv3(torch.relu(instance_batch_norm(a, self.bn3, 1e-3, fuse))) + x


class OrderAwareBranch(nn.Module):
    """pool -> 2 x OAFilter -> unpool. ``(B, C, N)`` -> ``(B, C, N)``.

    Args:
        index: 1 or 2, the stage of the pruning module (only used for the official names
            ``down_i``, ``l_i``, ``up_i``).
    """

    def __init__(self, channels: int, clusters: int, index: int):
        super().__init__()
        self.pool = DiffPool(channels, clusters)
        self.filters = nn.Sequential(OAFilter(channels, clusters), OAFilter(channels, clusters))
        self.unpool = DiffUnpool(channels, clusters)
        self.official_names = {"pool": f"down_{index}", "filters": f"l{index}",
                               "unpool": f"up_{index}"}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.unpool(x, self.filters(self.pool(x)))
