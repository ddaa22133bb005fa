"""BCLNet: two pruning modules, a weighted eight-point and full-size verification."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from bclfilter.geometry import (
    reweighted_eight_point,
    symmetric_epipolar_distance,
    weighted_eight_point,
)
from bclfilter.model.config import BCLNetConfig
from bclfilter.model.precision import autocast, check_precision, float32_region, resolve_precision
from bclfilter.model.pruning_module import PruningModule

IMPLS = ("fast", "reference")


@dataclass
class BCLNetOutput:
    """What ``BCLNet.forward`` returns (B pairs, N input correspondences, ``(N1, N2) =
    config.kept_sizes(N)``: ``N1 = floor(N*ratio)``, ``N2 = floor(N1*ratio)`` unless a
    ``config.min_kept`` floor keeps more of a small input).

    Attributes:
        logits: the five logit tensors the loss supervises, ``[w0 (B, N), w1 (B, N),
            w0' (B, N1), w1' (B, N1), m (B, N2)]``. w0'/w1' follow the order of ``kept[0]``,
            m the order of ``kept[1]``.
        kept: ``[idx0 (B, N1), idx1 (B, N2)]`` int64 indices INTO THE INPUT of the points kept
            by pruning module 0 and 1 (highest w1, resp. w1', first), so labels can be
            gathered outside the model: ``labels[:, idx0]`` pairs with w0'/w1'.
        E_hat: ``(B, 3, 3)`` essential matrix of the weighted eight-point (after the
            ``config.irls_steps`` re-solves, if any), unit Frobenius norm (sign arbitrary),
            convention ``x2^T E x1 = 0``.
        residuals: ``(B, N)`` symmetric epipolar distance of every input under ``E_hat``
            (normalized coordinates): the full-size verification.
        scores: ``(B, N)`` inlier score in [0, 1], the per-correspondence weight omega of the
            final verification: ``scores = th / (th + residuals)`` with ``th`` the inlier
            threshold (1e-4). It is 1 on the epipolar curve, exactly 0.5 at the threshold, and
            ``scores > 0.5`` is the same decision as ``residuals < th``.
        eight_point_weights: ``(B, N2)`` the network's normalized eight-point weights on
            ``kept[1]`` (the first solve's; re-solves multiply them by verification scores).
        guide_scores: ``(B, N)`` the verification scores under the first (single) solve, the
            paper's ``E_hat``; the same tensor as ``scores`` when ``config.irls_steps`` is 0.
            The guided estimators of the default path rank the matches by them: a ranking by
            the re-solved E is narrower, and measured worse for them on the generated suites
            (docs/decisions.md).
        E_guide: ``(B, 3, 3)`` the first (single) solve those scores come from; ``E_hat``
            itself when ``config.irls_steps`` is 0. The pipeline scores matches the network
            did not see under it (``PipelineConfig.network_max_points``).
    """

    logits: list[torch.Tensor]
    kept: list[torch.Tensor]
    E_hat: torch.Tensor
    residuals: torch.Tensor
    scores: torch.Tensor
    eight_point_weights: torch.Tensor
    guide_scores: torch.Tensor | None = None
    E_guide: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.guide_scores is None:
            self.guide_scores = self.scores
        if self.E_guide is None:
            self.E_guide = self.E_hat

    @property
    def inliers(self) -> torch.Tensor:
        """``(B, N)`` bool: full-size verification ``residuals < inlier_threshold``."""
        return self.scores > 0.5


def verification_scores(x: torch.Tensor, e: torch.Tensor, threshold: float
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """The full-size verification: ``residuals (B, N)``, the symmetric epipolar distance of
    ``x (B, N, 4)`` under ``e (B, 3, 3)``, and ``scores = th / (th + residuals)``."""
    residuals = symmetric_epipolar_distance(x, e)
    return residuals, threshold / (threshold + residuals)


def eight_point_and_verify(x: torch.Tensor, x_kept: torch.Tensor, weights: torch.Tensor,
                           config: BCLNetConfig
                           ) -> tuple[torch.Tensor, ...]:
    """The network's last step: the weighted eight-point on the kept points (conditioned as
    ``config.eight_point`` says, re-solved ``config.irls_steps`` times as
    ``geometry.reweighted_eight_point`` does) and the full-size verification of every input.
    Shared with the exported models (``bclfilter.export``), which run it outside the exported
    graph.

    Args:
        x: ``(B, N, 4)`` all correspondences (normalized coordinates).
        x_kept: ``(B, N2, 4)`` the points the second pruning module kept.
        weights: ``(B, N2)`` their eight-point weights.
    Returns:
        ``E_hat (B, 3, 3)``, ``residuals (B, N)`` (symmetric epipolar distance),
        ``scores (B, N)`` (``th / (th + residual)``, ``th = config.inlier_threshold``),
        ``guide_scores (B, N)`` (the same under the first solve; ``scores`` itself when there
        are no re-solves), ``E_guide (B, 3, 3)`` (the first solve).
    """
    conditioned = config.eight_point == "conditioned"
    th = config.inlier_threshold
    e_first = weighted_eight_point(x_kept, weights, conditioned=conditioned)
    residuals, scores = verification_scores(x, e_first, th)
    if not config.irls_thresholds:
        return e_first, residuals, scores, scores, e_first
    e_hat = reweighted_eight_point(x_kept, weights, config.irls_thresholds,
                                   conditioned=conditioned, start=e_first)
    return (e_hat, *verification_scores(x, e_hat, th), scores, e_first)


class BCLNet(nn.Module):
    """BCLNet (Miao et al., AAAI 2024).

    Args:
        config: a ``BCLNetConfig`` (default: the outdoor model, 150 clusters).
        impl: ``"fast"`` (default) or ``"reference"``: how the grouped graph convolutions and
            their k-NN searches are computed (see ``bclfilter.model.graph_conv``). Both use the
            same parameters and state dict and compute the same function; ``"reference"`` is
            the literal formulation, kept for tests and benchmarks. Switch later with
            :meth:`set_impl`.
        precision: ``"auto"`` (default), ``"bf16"`` or ``"fp32"``: bfloat16 matrix products
            where the device has fast bfloat16 units (``"auto"``), always (``"bf16"``) or
            never (``"fp32"``); k-NN distances, classifier logits, the eight-point and the
            verification stay float32 (``bclfilter.model.precision``). Parameters stay
            float32 either way. Switch later with :meth:`set_precision`.

    ``forward(x)``: ``x (B, N, 4)`` correspondences ``[x1 y1 x2 y2]`` normalized by each
    camera's intrinsics; ``N >= config.min_correspondences`` (32 by default), else
    ``ValueError``. Returns a ``BCLNetOutput``.
    """

    def __init__(self, config: BCLNetConfig | None = None, impl: str = "fast",
                 precision: str = "auto"):
        super().__init__()
        self.config = config = config or BCLNetConfig()
        common = dict(channels=config.channels, clusters=config.clusters, heads=config.heads,
                      reduction=config.reduction, shared_graph=config.graph == "shared")
        self.pruning_0 = PruningModule(4, k=config.knn[0], groups=config.groups[0], head=False,
                                       **common)
        self.pruning_1 = PruningModule(6, k=config.knn[1], groups=config.groups[1], head=True,
                                       **common)
        self.official_names = {"pruning_0": "ds_0", "pruning_1": "ds_1"}
        self.set_impl(impl)
        self.set_precision(precision)

    def set_impl(self, impl: str) -> BCLNet:
        """Select ``"fast"`` or ``"reference"`` graph convolutions; returns ``self``."""
        if impl not in IMPLS:
            raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
        for module in self.modules():
            if hasattr(module, "impl") and module is not self:
                module.impl = impl
        self.impl = impl
        return self

    def set_precision(self, precision: str) -> BCLNet:
        """Select ``"auto"``, ``"bf16"`` or ``"fp32"`` (see the class docstring); returns
        ``self``. ``"auto"`` is resolved per forward from the input's device."""
        self.precision = check_precision(precision)
        return self

    def resolved_precision(self, device: torch.device | str | None = None) -> str:
        """``"fp32"`` or ``"bf16"``: what the forward uses on ``device`` (default: the
        parameters' device)."""
        if device is None:
            device = next(self.parameters()).device
        return resolve_precision(self.precision, device)

    def forward(self, x: torch.Tensor) -> BCLNetOutput:
        if x.dim() != 3 or x.shape[-1] != 4:
            raise ValueError(f"BCLNet expects correspondences of shape (B, N, 4), "
                             f"got {tuple(x.shape)}")
        b, n, _ = x.shape
        n_min = self.config.min_correspondences
        if n < n_min:
            raise ValueError(f"BCLNet needs at least {n_min} correspondences per pair "
                             f"(k-NN graphs of k={self.config.knn} and an eight-point on "
                             f"N/4 >= 8 points), got N={n}")
        x = x.float() if x.dtype in (torch.float16, torch.bfloat16) else x
        with autocast(self.resolved_precision(x.device), x.device):
            return self._forward(x, b, n)

    def _forward(self, x: torch.Tensor, b: int, n: int) -> BCLNetOutput:
        # Pruning module 0 on all N points.
        _, w0, w1 = self.pruning_0(x.transpose(1, 2))
        n1, n2 = self.config.kept_sizes(n)
        w1_kept, idx0 = torch.topk(w1, n1, dim=1, sorted=True)
        x1 = torch.gather(x, 1, idx0.unsqueeze(-1).expand(b, n1, 4))
        w0_kept = torch.gather(w0, 1, idx0)
        weights = torch.relu(torch.tanh(torch.stack([w0_kept, w1_kept], dim=-1))).detach()

        # Pruning module 1 on the kept half, with module 0's weights as extra channels.
        feats, w0b, w1b = self.pruning_1(torch.cat([x1, weights], dim=-1).transpose(1, 2))
        idx1_local = torch.topk(w1b, n2, dim=1, sorted=True)[1]
        x2 = torch.gather(x1, 1, idx1_local.unsqueeze(-1).expand(b, n2, 4))
        feats = torch.gather(feats, 2, idx1_local.unsqueeze(1).expand(b, feats.shape[1], n2))
        head = self.pruning_1.predict_head(feats)                    # (B, 2, N2)
        mask_logit, weight_logit = head[:, 0], head[:, 1]

        # Weighted eight-point on the N2 survivors, then full-size verification (float32 or
        # float64 as the input, never bfloat16).
        with float32_region(x.device):
            w = torch.exp(weight_logit) * torch.sigmoid(mask_logit)
            w = w / (w.sum(dim=-1, keepdim=True) + 1e-5)
            e_hat, residuals, scores, guide, e_guide = eight_point_and_verify(x, x2, w,
                                                                             self.config)
        return BCLNetOutput(
            logits=[w0, w1, w0b, w1b, mask_logit],
            kept=[idx0, torch.gather(idx0, 1, idx1_local)],
            E_hat=e_hat, residuals=residuals, scores=scores, eight_point_weights=w,
            guide_scores=guide, E_guide=e_guide)
