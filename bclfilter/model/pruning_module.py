"""Pruning module: one stage of BCLNet's coarse-to-fine pruning (Figure 2 of the paper).

stem -> 3 ResNet blocks -> stage A -> logit w0 -> stage B -> ResNet block -> logit w1, where a
stage runs BCMA (global consensus) and the Order-Aware branch (local consensus) in parallel on
the same features and fuses them with BCR.
"""

from __future__ import annotations

import torch
from torch import nn

from bclfilter.model.bcma import BCMA
from bclfilter.model.bcr import BCR
from bclfilter.model.graph_conv import knn_graph, reference_knn
from bclfilter.model.layers import Conv1x1, PointwiseBlock
from bclfilter.model.order_aware import OrderAwareBranch
from bclfilter.model.precision import float32_region
from bclfilter.model.resnet_block import ResNetBlock


class ConsensusStage(nn.Module):
    """``BCR(concat[BCMA(x), OrderAware(x)])``. ``(B, C, N)`` -> ``(B, C, N)``.

    Args:
        index: 1 or 2, position inside the pruning module (official names only).
    """

    def __init__(self, channels: int, clusters: int, k: int, groups: int, heads: int,
                 reduction: int, index: int):
        super().__init__()
        self.bcma = BCMA(channels, heads, k, groups)
        self.order_aware = OrderAwareBranch(channels, clusters, index)
        self.bcr = BCR(channels, k, groups, reduction)
        # Officially these sit directly in the pruning module: resfomer_i, down_i/l_i/up_i,
        # embed_0i.
        self.official_names = {"bcma": f"resfomer_{index}", "order_aware": "",
                               "bcr": f"embed_0{index}"}

    def forward(self, x: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        return self.bcr(torch.cat([self.bcma(x, graph), self.order_aware(x)], dim=1), graph)


class PruningModule(nn.Module):
    """One pruning module.

    Args:
        in_channels: 4 for module 0 (coordinates), 6 for module 1 (coordinates plus the two
            weights of module 0).
        channels, clusters, k, groups, heads, reduction: see ``BCLNetConfig``.
        head: whether this module carries the final head (ResNet block + conv1x1 C->2) that
            predicts the eight-point mask and weight logits (module 1 only).
        shared_graph: search one k-NN graph on the encoder's output and give it to every
            graph convolution of both stages (``BCLNetConfig.graph == "shared"``) instead of
            letting each search its own.

    ``forward(x)``: ``x (B, in_channels, N)`` -> ``(features (B, C, N), w0 (B, N), w1 (B, N))``.
    """

    def __init__(self, in_channels: int, channels: int, clusters: int, k: int, groups: int,
                 heads: int, reduction: int, head: bool, shared_graph: bool = False):
        super().__init__()
        self.k = k
        self.shared_graph = shared_graph
        self.impl = "fast"   # how the shared graph is searched, as in GroupedGraphConv
        self.stem = PointwiseBlock(in_channels, channels)
        self.encoder = nn.Sequential(*(ResNetBlock(channels, channels) for _ in range(3)))
        self.stage_a = ConsensusStage(channels, clusters, k, groups, heads, reduction, 1)
        self.stage_b = ConsensusStage(channels, clusters, k, groups, heads, reduction, 2)
        self.classifier_0 = Conv1x1(channels, 1)
        self.refine = ResNetBlock(channels, channels)
        self.classifier_1 = Conv1x1(channels, 1)
        self.official_names = {"stem": "conv", "encoder": "embed_00", "stage_a": "",
                               "stage_b": "", "classifier_0": "linear_0",
                               "refine": "embed_1.0", "classifier_1": "linear_1"}
        if head:
            self.head_block = ResNetBlock(channels, channels)
            self.head_linear = Conv1x1(channels, 2)
            self.official_names.update(head_block="embed_2", head_linear="linear_2")
        else:
            self.head_block = None
            self.head_linear = None

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.encoder(self.stem(x))
        graph = None
        if self.shared_graph:
            graph = knn_graph(out, self.k) if self.impl == "fast" else reference_knn(out, self.k)
        out = self.stage_a(out, graph)
        w0 = self._classify(self.classifier_0, out)
        out = self.refine(self.stage_b(out, graph))
        w1 = self._classify(self.classifier_1, out)
        return out, w0, w1

    @staticmethod
    def _classify(linear: Conv1x1, features: torch.Tensor) -> torch.Tensor:
        """``(B, C, N)`` -> ``(B, N)`` logits in float32 (also under bf16 autocast: the
        pruning top-k ranks them, and bfloat16 rounding would tie thousands of them)."""
        with float32_region(features.device):
            dtype = torch.promote_types(features.dtype, torch.float32)
            return linear(features.to(dtype)).squeeze(1)

    def predict_head(self, features: torch.Tensor) -> torch.Tensor:
        """Eight-point logits of the kept points: ``(B, C, M)`` -> ``(B, 2, M)`` (mask, weight)."""
        if self.head_block is None:
            raise RuntimeError("this pruning module has no head")
        with float32_region(features.device):  # feeds the eight-point: float32
            dtype = torch.promote_types(features.dtype, torch.float32)
            return self.head_linear(self.head_block(features.to(dtype)))
