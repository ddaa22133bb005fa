"""BCMA: bilateral consensus mining attention (the global-consensus branch).

A transformer-style block whose attention runs across CHANNELS (C/heads x C/heads maps per
head), so its cost is linear in N apart from the k-NN searches. Query, key and value each get
their own local context from a grouped graph convolution on their own k-NN graph.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from bclfilter.model.graph_conv import GroupedGraphConv
from bclfilter.model.layers import Conv1x1, PointwiseBlock, layer_norm_channels
from bclfilter.model.resnet_block import ResNetBlock


class BCMAttention(nn.Module):
    """Channel attention with local context embedding.

    Input ``z`` ``(B, C, N)`` (already layer-normalized), output ``(B, C, N)`` =
    ``project_out(A v) + z`` with ``A = softmax(tau * q_hat k_hat^T)`` per head, q_hat and k_hat
    L2-normalized over the N points.
    """

    def __init__(self, channels: int, heads: int, k: int, groups: int):
        super().__init__()
        self.heads = heads
        self.temperature = nn.Parameter(torch.ones(heads, 1, 1))
        self.q_embed = PointwiseBlock(channels, channels, instance_norm_eps=1e-3)
        self.k_embed = PointwiseBlock(channels, channels, instance_norm_eps=1e-3)
        self.v_embed = PointwiseBlock(channels, channels, instance_norm_eps=1e-3)
        self.q_graph = GroupedGraphConv(channels, k, groups)
        self.k_graph = GroupedGraphConv(channels, k, groups)
        self.v_graph = GroupedGraphConv(channels, k, groups)
        self.project_out = Conv1x1(channels, channels)
        self.official_names = {"q_embed": "query_filter", "k_embed": "key_filter",
                               "v_embed": "value_filter", "q_graph": "gcn_q",
                               "k_graph": "gcn_k", "v_graph": "gcn_v"}

    def forward(self, z: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        b, c, n = z.shape
        q = self.q_graph(self.q_embed(z), graph).reshape(b, self.heads, c // self.heads, n)
        k = self.k_graph(self.k_embed(z), graph).reshape(b, self.heads, c // self.heads, n)
        v = self.v_graph(self.v_embed(z), graph).reshape(b, self.heads, c // self.heads, n)
        q = F.normalize(q, dim=-1)
        k = F.normalize(k, dim=-1)
        attn = torch.softmax(torch.matmul(q, k.transpose(-2, -1)) * self.temperature, dim=-1)
        out = torch.matmul(attn, v).reshape(b, c, n)
        return self.project_out(out) + z


class BCMA(nn.Module):
    """``x = x + Attn(LN1(x)); x = x + ResNetBlock(LN2(x))``. ``(B, C, N)`` -> ``(B, C, N)``.

    ``graph``: an optional ``(B, N, k)`` k-NN graph for all three graph convolutions (see
    ``BCLNetConfig.graph``); by default each builds its own.
    """

    def __init__(self, channels: int, heads: int, k: int, groups: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(channels)
        self.attention = BCMAttention(channels, heads, k, groups)
        self.norm2 = nn.LayerNorm(channels)
        self.ffn = ResNetBlock(channels, channels)
        self.official_names = {"attention": "attn"}

    def forward(self, x: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attention(layer_norm_channels(x, self.norm1), graph)
        return x + self.ffn(layer_norm_channels(x, self.norm2))
