"""Grouped graph convolution (the paper's "annular convolution") and its k-NN graph.

For every point i, take its k nearest neighbours in the current feature space (the point
itself first), in distance order. The edge feature of neighbour j is ``[f_i, f_i - f_j]``. The
k neighbours form ``groups`` consecutive groups of ``s = k // groups``; a (1 x s) convolution
with stride s turns each group into one vector, then a (1 x groups) convolution aggregates the
groups. Both convolutions are followed by BatchNorm and ReLU.

Two implementations compute the same function from the same parameters:

* ``"reference"``: the formulation above, literally: an edge tensor ``(B, 2C, N, k)`` and two
  ``Conv2d``. Kept as the correctness reference for tests and the speed benchmark.
* ``"fast"`` (default): by linearity the group convolution of tap t (position t inside its
  group) with weight ``[A_t | B_t]`` on ``[f_i, f_i - f_j]`` is ``(A_t + B_t) f_i - B_t f_j``.
  So we project the features once per tap (``s + 1`` matrix products of ``C x C`` per point
  instead of ``k``, each over ``2C`` inputs), gather the tap projections at the neighbour
  indices and sum them; the edge tensor is never built. The group tensor stays channels-last
  ``(B, N, groups, C)`` so the aggregation convolution is one matrix product over
  ``groups * C`` inputs. In eval mode both BatchNorms are folded into the preceding linear
  maps. The k-NN search runs in row chunks with a set-maximum prefilter
  (:func:`knn_indices_chunked`), O(N * chunk) memory, and returns the same indices.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from bclfilter.model.layers import bn_affine
from bclfilter.model.precision import float32_region

#: Rows of the distance matrix computed at once by the chunked k-NN (memory O(chunk * N)).
KNN_CHUNK_ROWS = 512
#: Smallest N for which the chunked k-NN uses the set-maximum prefilter (measured crossover).
KNN_PREFILTER_MIN_N = 1536
#: Columns per interleaved set of the set-maximum prefilter of the chunked k-NN.
KNN_GROUPS = 16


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


def knn_indices_chunked(features: torch.Tensor, k: int, chunk: int | None = None,
                        groups: int = KNN_GROUPS) -> torch.Tensor:
    """Same result as :func:`knn_indices` (same distance formula, same rounding), faster and in
    O(N * chunk) memory.

    Per chunk of rows the distance rows are computed with the official formula; the N columns
    are dealt into ``nb = ceil(N / groups)`` interleaved column sets (set ``c`` holds columns
    ``c, c + nb, c + 2 nb, ...``), and only the ``k`` sets with the largest maxima are
    searched. Every one of the k nearest neighbours lies in one of them: a set holding a top-k
    value has a maximum at least that value, and if it were not among the k best sets there
    would be k values larger than a top-k value. This turns a top-k over N values per row into
    an element-wise maximum of ``groups`` contiguous slices (vectorised) and two top-k over
    ``nb`` and ``k * groups`` values. torch has no fused distance + top-k on CPU, hence written
    here. The candidates are kept in increasing column order, which makes the order of exact
    ties (duplicate correspondences) deterministic; it is not always the order a top-k over
    the whole row gives (torch.topk does not define one): with exactly duplicated points the
    two can pick different members of a tied group (measured: 2000 points with every feature
    column duplicated), with identical distance lists.

    Args:
        features: ``(B, C, N)``.
        k: neighbours per point, ``k <= N``.
        chunk: rows per chunk (default ``KNN_CHUNK_ROWS``).
    Returns:
        ``(B, N, k)`` int64 indices, nearest first.
    """
    features = features.detach()   # indices carry no gradient; out= products need none
    b, c, n = features.shape
    chunk = min(chunk or KNN_CHUNK_ROWS, n)
    ft = features.transpose(1, 2)                                    # (B, N, C) view
    sq = torch.sum(features ** 2, dim=1, keepdim=True)               # (B, 1, N)
    neg_sq = (-sq).expand(b, chunk, n)
    prefilter = n >= KNN_PREFILTER_MIN_N             # the prefilter pays off from about here
    nb = -(-n // groups)
    width = nb * groups if prefilter else n
    kb = min(k, nb)
    offsets = torch.arange(groups, device=features.device) * nb
    out = torch.empty(b, n, k, dtype=torch.long, device=features.device)
    # One distance buffer for all chunks; its padding columns (prefilter sets of equal size)
    # stay -inf. The "-|x_j|^2 + 2 x_i.x_j" part is one baddbmm (the add fused into the
    # matrix product, which measured about 20 % faster than a product and then an add).
    buf = torch.empty(b, chunk, width, dtype=features.dtype, device=features.device)
    if width > n:
        buf[:, :, n:] = float("-inf")
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        rows = stop - start
        if rows < chunk:  # the last, shorter chunk: its own buffer (views must stay dense)
            buf = torch.empty(b, rows, width, dtype=features.dtype, device=features.device)
            if width > n:
                buf[:, :, n:] = float("-inf")
        d = buf
        # -|x_j|^2 - (-2 x_i.x_j) - |x_i|^2, rounded exactly as knn_indices does it: the
        # product times 2 is exact, then one rounding for each of the two additions.
        if width == n:
            torch.baddbmm(neg_sq[:, :rows], ft[:, start:stop], features, alpha=2, out=d)
        else:
            d[:, :, :n] = torch.baddbmm(neg_sq[:, :rows], ft[:, start:stop], features, alpha=2)
        d[:, :, :n].sub_(sq[:, :, start:stop].transpose(1, 2))     # (B, R, N)
        if not prefilter:
            out[:, start:stop] = d.topk(k, dim=-1)[1]
            continue
        best = d.view(b, rows, groups, nb).amax(dim=2).topk(kb, dim=-1, sorted=False)[1]
        best = best.sort(dim=-1).values
        # Candidates in increasing column order: exact ties resolve deterministically.
        cand = (best.unsqueeze(2) + offsets.view(groups, 1)).view(b, rows, groups * kb)
        sel = torch.gather(d, 2, cand).topk(k, dim=-1)[1]
        out[:, start:stop] = torch.gather(cand, 2, sel)
    return out


def _at_least_float32(x: torch.Tensor) -> torch.Tensor:
    return x.to(torch.promote_types(x.dtype, torch.float32))


def knn_graph(features: torch.Tensor, k: int) -> torch.Tensor:
    """The k-NN graph the fast graph convolution uses: :func:`knn_indices_chunked` on the
    features in (at least) float32, also inside a bfloat16 autocast region (a neighbour
    swapped by bfloat16 rounding would change the graph). ``(B, C, N)`` -> ``(B, N, k)``."""
    with float32_region(features.device):
        return knn_indices_chunked(_at_least_float32(features), k)


def reference_knn(features: torch.Tensor, k: int) -> torch.Tensor:
    """The reference implementation's k-NN graph: :func:`knn_indices` (one N x N distance
    matrix, no loops, so that a traced export keeps N dynamic) in (at least) float32.
    ``(B, C, N)`` -> ``(B, N, k)``."""
    with float32_region(features.device):
        return knn_indices(_at_least_float32(features), k)


def group_sums(taps: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """Sum of the tap rows of every neighbour group: ``out[i] = sum_t taps[rows[i, t]]``.

    ``embedding_bag(mode="sum")`` is exactly this gather-and-sum in one op; unlike
    ``index_select`` + ``sum`` it never builds the ``(M, s, C)`` tensor (docs/decisions.md).

    Args:
        taps: ``(R, C)`` tap projections.
        rows: ``(M, s)`` int64 row indices into ``taps``.
    Returns:
        ``(M, C)``, dtype of ``taps``.
    """
    return F.embedding_bag(rows, taps, mode="sum")


def _batch_norm_rows(x: torch.Tensor, bn: nn.BatchNorm1d | nn.BatchNorm2d) -> torch.Tensor:
    """``bn`` applied to ``x (M, C)`` (channels last), training or eval, same statistics and
    running-average update as the module on its own layout."""
    if bn.training and bn.momentum is None:
        raise NotImplementedError("cumulative-average BatchNorm (momentum=None) not supported")
    if bn.training and bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)
    return F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias,
                        training=bn.training or bn.running_mean is None,
                        momentum=bn.momentum if bn.momentum is not None else 0.0, eps=bn.eps)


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

    ``forward(x, idx=None)``: ``x (B, C, N)`` -> ``(B, C, N)``. ``idx (B, N, k')``, ``k' >= k``,
    is a k-NN graph computed elsewhere (nearest first; its first ``k`` columns are used); by
    default the convolution builds the graph of its own input, as the paper does.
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

        self.impl = "fast"

    def forward(self, x: torch.Tensor, idx: torch.Tensor | None = None) -> torch.Tensor:
        if idx is not None:
            idx = idx[..., :self.k]
        if self.impl == "fast":
            return self._forward_fast(x, idx)
        return self._forward_reference(x, idx)

    def _forward_fast(self, x: torch.Tensor, idx: torch.Tensor | None) -> torch.Tensor:
        b, c, n = x.shape
        k, g = self.k, self.groups
        s = k // g
        if idx is None:
            idx = knn_graph(x, k)                                    # (B, N, k)
        w = self.group_conv.weight[:, :, 0, :]                       # (C, 2C, s)
        w_centre = (w[:, :c] + w[:, c:]).sum(dim=2)                  # (C, C)
        w_taps = w[:, c:].permute(2, 0, 1).reshape(s * c, c)         # (s*C, C): tap-major
        bias = self.group_conv.bias
        w_agg = self.aggregate_conv.weight[:, :, 0, :].permute(0, 2, 1).reshape(c, g * c)
        b_agg = self.aggregate_conv.bias
        fold = not self.training
        if fold:  # eval: BN is a fixed affine map; fold it into the linear maps before it
            s1, t1 = bn_affine(self.group_bn)
            w_centre, w_taps = w_centre * s1[:, None], w_taps * s1.repeat(s)[:, None]
            bias = bias * s1 + t1
            s2, t2 = bn_affine(self.aggregate_bn)
            w_agg, b_agg = w_agg * s2[:, None], b_agg * s2 + t2
        xt = x.transpose(1, 2).reshape(b * n, c)                     # (B*N, C)
        centre = torch.addmm(bias, xt, w_centre.t())                 # (B*N, C)
        taps = (xt @ w_taps.t()).view(b * n * s, c)                  # row (p*s + t) = B_t f_p
        # Row of tap t of neighbour j = (batch offset + j) * s + t, t = position mod s.
        base = (torch.arange(b, device=x.device) * n).view(b, 1, 1)
        rows = ((idx + base) * s + torch.arange(k, device=x.device) % s).view(b * n * g, s)
        gathered = group_sums(taps, rows).view(b * n, g, c)          # (B*N, g, C)
        groups = (centre.unsqueeze(1) - gathered).view(b * n * g, c)
        if not fold:
            groups = _batch_norm_rows(groups, self.group_bn)
        groups = torch.relu(groups).view(b * n, g * c)
        out = torch.addmm(b_agg, groups, w_agg.t())                  # (B*N, C)
        if not fold:
            out = _batch_norm_rows(out, self.aggregate_bn)
        return torch.relu(out).view(b, n, c).transpose(1, 2)

    def _forward_reference(self, x: torch.Tensor, idx: torch.Tensor | None) -> torch.Tensor:
        if idx is None:
            idx = reference_knn(x, self.k)
        edges = edge_features(x, idx)                                # (B, 2C, N, k)
        out = torch.relu(self.group_bn(self.group_conv(edges)))     # (B, C, N, groups)
        out = torch.relu(self.aggregate_bn(self.aggregate_conv(out)))  # (B, C, N, 1)
        return out.squeeze(3)
