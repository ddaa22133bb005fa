"""The BCLNet training loss (paper, Sec. "Loss"; ARCHITECTURE.md "Loss").

L = classif_weight * sum_i L_cls(logit_i) + essential_weight * L_ess   (L_ess after a warm-up)

L_cls is a binary cross-entropy per supervised output (w0, w1, w0', w1', m), positives being
correspondences whose ground-truth symmetric epipolar distance is below the threshold, with
an adaptive temperature on positives and a per-pair positive weight that balances classes.
L_ess is the clamped symmetric epipolar distance of "virtual" correspondences (a grid moved
onto the ground-truth geometry) under the predicted E_hat.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from bclfilter.geometry import symmetric_epipolar_distance
from bclfilter.model import BCLNetOutput


def stage_labels(ys: torch.Tensor, out: BCLNetOutput) -> list[torch.Tensor]:
    """Ground-truth distances aligned with ``out.logits``.

    Args:
        ys: ``(B, N)`` ground-truth symmetric epipolar distances of the input.
    Returns:
        ``[ys, ys, ys[kept0], ys[kept0], ys[kept1]]``, shapes as the five logits.
    """
    kept0 = torch.gather(ys, 1, out.kept[0])
    return [ys, ys, kept0, kept0, torch.gather(ys, 1, out.kept[1])]


def classification_loss(logits: torch.Tensor, ys: torch.Tensor, threshold: float = 1e-4
                        ) -> torch.Tensor:
    """BCE with adaptive temperature for one output.

    Positives: ``ys < threshold``. Each positive's logit is scaled by
    ``tau = exp(-|ys - threshold| / threshold)``: exp(-1) for an exact match, 1 at the
    threshold, so positives near the decision boundary get the sharpest logits; negatives use
    tau = 1. ``pos_weight = max(#neg / #pos, 1)`` per pair, with both
    counts floored at 1.

    Args:
        logits: ``(B, M)``.
        ys: ``(B, M)`` ground-truth distances.
    Returns:
        scalar, mean over all B * M entries.
    """
    with torch.no_grad():
        is_pos = (ys < threshold).to(logits.dtype)
        pos = is_pos.sum(dim=1, keepdim=True).clamp_min(1.0)
        neg = (1.0 - is_pos).sum(dim=1, keepdim=True).clamp_min(1.0)
        pos_weight = (neg / pos).clamp_min(1.0)
        tau = torch.where(is_pos > 0, torch.exp(-(ys - threshold).abs() / threshold),
                          torch.ones_like(ys))
    return F.binary_cross_entropy_with_logits(tau * logits, is_pos, pos_weight=pos_weight)


def essential_loss(e_hat: torch.Tensor, virtual: torch.Tensor, margin: float = 0.1
                   ) -> torch.Tensor:
    """``mean(min(d_sym(virtual; E_hat), margin))``.

    Args:
        e_hat: ``(B, 3, 3)``.
        virtual: ``(B, M, 4)`` virtual correspondences exactly on the ground-truth geometry.
    """
    d = symmetric_epipolar_distance(virtual, e_hat)
    return torch.clamp(d, max=margin).mean()


def distillation_loss(student: BCLNetOutput, teacher: BCLNetOutput) -> torch.Tensor:
    """Binary cross-entropy of the student's first pruning module's two logit maps (w0, w1;
    every input point, so both networks' outputs line up) against the teacher's
    probabilities. A dense target for every point, where the ground truth only says in or
    out; the later stages rank different kept sets in the two networks and are left to the
    paper loss.

    Args:
        student, teacher: outputs for the same ``(B, N, 4)`` input.
    Returns:
        scalar, mean over both maps and all B * N entries.
    """
    terms = [F.binary_cross_entropy_with_logits(s, torch.sigmoid(t.detach()))
             for s, t in zip(student.logits[:2], teacher.logits[:2])]
    return sum(terms) / len(terms)


@dataclass(frozen=True)
class BCLNetLoss:
    """The paper's loss with its defaults (lambda = 0.5 after 20k of 500k iterations).

    Attributes:
        classif_weight: weight of the summed classification terms (1.0).
        essential_weight: lambda (0.5).
        essential_start: first iteration with the essential term (paper: 20,000 of 500,000;
            ``for_run(iters)`` scales it to a run's length).
        threshold: inlier threshold on the symmetric epipolar distance (1e-4).
        margin: clamp of the essential term (0.1).
    """

    classif_weight: float = 1.0
    essential_weight: float = 0.5
    essential_start: int = 20_000
    threshold: float = 1e-4
    margin: float = 0.1

    @classmethod
    def for_run(cls, iterations: int, **kw) -> "BCLNetLoss":
        """Same warm-up fraction as the paper (4 % of the run) for a run of ``iterations``."""
        return cls(essential_start=int(round(iterations * 20_000 / 500_000)), **kw)

    def __call__(self, out: BCLNetOutput, ys: torch.Tensor, virtual: torch.Tensor, step: int
                 ) -> tuple[torch.Tensor, dict[str, float]]:
        """Total loss and its parts.

        Args:
            out: the model output for a batch.
            ys: ``(B, N)`` ground-truth symmetric epipolar distances.
            virtual: ``(B, M, 4)`` virtual correspondences of the ground truth.
            step: the iteration (decides whether the essential term is on).
        Returns:
            ``(loss, parts)`` with ``parts`` = floats ``cls``, ``ess``, ``cls_0`` ... ``cls_4``.
        """
        parts: dict[str, float] = {}
        cls_total = 0.0
        for i, (logit, y) in enumerate(zip(out.logits, stage_labels(ys, out))):
            term = classification_loss(logit, y, self.threshold)
            parts[f"cls_{i}"] = float(term.detach())
            cls_total = cls_total + term
        ess = essential_loss(out.E_hat, virtual, self.margin)
        loss = self.classif_weight * cls_total
        if self.essential_weight > 0 and step >= self.essential_start:
            loss = loss + self.essential_weight * ess
        parts["cls"] = float(cls_total.detach())
        parts["ess"] = float(ess.detach())
        parts["loss"] = float(loss.detach())
        return loss, parts
