"""Small building pieces shared by the BCLNet blocks.

Layout convention for the whole model package: features are ``(B, C, N)`` (batch, channels,
correspondences); a "pointwise conv" is :class:`Conv1x1`, an ``nn.Conv1d(c_in, c_out, 1)`` (same
parameters, same state dict) that is the same per-point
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


class Conv1x1(nn.Conv1d):
    """Per-point linear layer ``(B, C_in, N)`` -> ``(B, C_out, N)``: ``nn.Conv1d(c_in, c_out, 1)``.

    With ``impl = "fast"`` (default) it runs as one batched matrix product with the bias as
    its initial value, about 3x faster on CPU than the convolution path (which goes through a
    layout conversion for a kernel of size 1); ``"reference"`` uses ``nn.Conv1d.forward``.
    """

    def __init__(self, c_in: int, c_out: int):
        super().__init__(c_in, c_out, 1)
        self.impl = "fast"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.impl == "reference":
            return super().forward(x)
        b, _, n = x.shape
        return torch.baddbmm(self.bias.view(1, -1, 1).expand(b, -1, n),
                             self.weight[:, :, 0].expand(b, -1, -1), x)


def instance_norm(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """InstanceNorm without affine parameters: normalize each channel over the N points.

    Args:
        x: ``(B, C, N)``.
    Returns:
        ``(B, C, N)``.
    """
    return F.instance_norm(x, eps=eps)


def layer_norm_channels(x: torch.Tensor, norm: nn.LayerNorm) -> torch.Tensor:
    """LayerNorm over the C channels of each point. ``x``: ``(B, C, N)`` -> ``(B, C, N)``."""
    return norm(x.transpose(1, 2)).transpose(1, 2)


def bn_affine(bn: nn.BatchNorm1d | nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """Eval-mode BatchNorm as ``x * scale + shift``: ``(scale (C,), shift (C,))``."""
    scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
    return scale, bn.bias - bn.running_mean * scale


def instance_batch_norm(x: torch.Tensor, bn: nn.BatchNorm1d, eps: float, fuse: bool
                        ) -> torch.Tensor:
    """``bn(instance_norm(x, eps))`` on ``(B, C, N)``.

    With ``fuse`` and ``bn`` in eval mode, the BatchNorm is a fixed per-channel affine map and
    is passed to the InstanceNorm as its affine weight and bias: one pass over the tensor
    instead of two, the same function up to float rounding.
    """
    if fuse and not bn.training:
        scale, shift = bn_affine(bn)
        return F.instance_norm(x, weight=scale, bias=shift, eps=eps)
    return bn(instance_norm(x, eps))


class PointwiseBlock(nn.Module):
    """conv1x1 -> [InstanceNorm] -> BatchNorm -> ReLU on ``(B, C_in, N)`` -> ``(B, C_out, N)``.

    Args:
        c_in, c_out: channels.
        instance_norm_eps: if given, an InstanceNorm (no affine) with this eps sits between the
            convolution and the BatchNorm, as in BCMA's query/key/value filters.
    """

    def __init__(self, c_in: int, c_out: int, instance_norm_eps: float | None = None):
        super().__init__()
        self.conv = Conv1x1(c_in, c_out)
        self.bn = nn.BatchNorm1d(c_out)
        self.instance_norm_eps = instance_norm_eps
        self.impl = "fast"
        # Official: Sequential(Conv, [IN,] BN, ReLU).
        self.official_names = {"conv": "0", "bn": "2" if instance_norm_eps is not None else "1"}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.instance_norm_eps is not None:
            return torch.relu(instance_batch_norm(x, self.bn, self.instance_norm_eps,
                                                  self.impl == "fast"))
        return torch.relu(self.bn(x))
