"""BCR: bilateral consensus recalibration, fusing the global (BCMA) and local (Order-Aware)
branches and re-weighting channels with a local (graph) plus global (pooled) attention."""

from __future__ import annotations

import torch
from torch import nn

from bclfilter.model.graph_conv import GroupedGraphConv
from bclfilter.model.layers import Conv1x1, PointwiseBlock
from bclfilter.model.resnet_block import ResNetBlock


class RecalibrationWeight(nn.Module):
    """Per-point, per-channel weights in (0, 1): ``sigmoid(local(p) + global(p))``.

    ``p = [conv1x1, BN, ReLU](x)``; local = grouped graph conv on the k-NN graph of
    ``[conv1x1, BN, ReLU](p)``; global = [mean over points, conv1x1 C->C/r, BN, ReLU,
    conv1x1 C/r->C, BN](p). Input ``(B, C, N)``, output ``(B, C, N)``.
    """

    def __init__(self, channels: int, k: int, groups: int, reduction: int):
        super().__init__()
        inner = channels // reduction
        self.project = PointwiseBlock(channels, channels)
        self.knn_project = PointwiseBlock(channels, channels)
        self.local = GroupedGraphConv(channels, k, groups)
        self.global_conv1 = Conv1x1(channels, inner)
        self.global_bn1 = nn.BatchNorm1d(inner)
        self.global_conv2 = Conv1x1(inner, channels)
        self.global_bn2 = nn.BatchNorm1d(channels)
        self.official_names = {"project": "project_be", "knn_project": "project_knn",
                               "local": "local_att", "global_conv1": "global_att.1",
                               "global_bn1": "global_att.2", "global_conv2": "global_att.4",
                               "global_bn2": "global_att.5"}

    def forward(self, x: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        p = self.project(x)
        local = self.local(self.knn_project(p), graph)                      # (B, C, N)
        g = p.mean(dim=2, keepdim=True)                              # (B, C, 1)
        g = self.global_bn2(self.global_conv2(torch.relu(self.global_bn1(self.global_conv1(g)))))
        return torch.sigmoid(local + g)


class BCR(nn.Module):
    """``x1 = ResNetBlock(2C->C)(concat); x = x1 * weight(x1); 3 x ResNetBlock(C)``.

    Input ``(B, 2C, N)`` (BCMA output and Order-Aware output concatenated), output
    ``(B, C, N)``; ``graph`` as in ``BCMA``.
    """

    def __init__(self, channels: int, k: int, groups: int, reduction: int):
        super().__init__()
        self.fuse = ResNetBlock(2 * channels, channels, pre=True)
        self.weight = RecalibrationWeight(channels, k, groups, reduction)
        self.blocks = nn.Sequential(*(ResNetBlock(channels, channels) for _ in range(3)))
        self.official_names = {"fuse": "resnet_1", "weight": "Weight", "blocks": "resnet_2"}

    def forward(self, x: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        x1 = self.fuse(x)
        return self.blocks(x1 * self.weight(x1, graph))
