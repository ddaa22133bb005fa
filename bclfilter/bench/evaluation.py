"""Evaluation of BCLNet per the protocol of the BCLNet / OANet line of work (PROTOCOL.md)."""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
import torch

from bclfilter.bench.metrics import classification_prf, summarize
from bclfilter.bench.pairs import INLIER_THRESHOLD
from bclfilter.geometry import pose_error_deg, recover_pose
from bclfilter.model import BCLNet


def network_only_pose(E_hat: np.ndarray, x: np.ndarray, residuals: np.ndarray
                      ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Relative pose of the paper's network-only protocol.

    ``cv2.recoverPose`` (cheirality only) on the 10 % of correspondences with the smallest
    residual under ``E_hat``.

    Args:
        E_hat: ``(3, 3)``. x: ``(N, 4)`` normalized. residuals: ``(N,)``.
    Returns:
        ``(R (3, 3), t (3,))``, or ``(None, None)`` if fewer than 5 points are usable or the
        estimate is not finite.
    """
    n_top = max(1, len(residuals) // 10)
    if len(residuals) <= n_top:
        return None, None
    th = np.sort(residuals)[n_top]
    mask = residuals < th
    if mask.sum() < 5 or not np.all(np.isfinite(E_hat)):
        return None, None
    R, t, _, _ = recover_pose(E_hat, x[mask, :2], x[mask, 2:])
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None, None
    return R, t


def pair_record(E_hat: np.ndarray, x: np.ndarray, residuals: np.ndarray, ys: np.ndarray,
                R_gt: np.ndarray, t_gt: np.ndarray) -> dict:
    """Errors and P/R/F of one pair for ``bclfilter.bench.metrics.summarize``.

    Predicted inliers are the full-size verification ``residuals < 1e-4``; ground truth is
    ``ys < 1e-4``.
    """
    R, t = network_only_pose(E_hat, x, residuals)
    err_R, err_t = pose_error_deg(R, t, R_gt, t_gt)
    p, r, f = classification_prf(residuals < INLIER_THRESHOLD, ys < INLIER_THRESHOLD)
    return {"err_R": float(err_R), "err_t": float(err_t), "precision": p, "recall": r, "f1": f}


@torch.no_grad()
def evaluate_network_only(model: BCLNet, xs: Sequence[np.ndarray], ys: Sequence[np.ndarray],
                          Rs: Sequence[np.ndarray], ts: Sequence[np.ndarray],
                          batch_size: int = 8, device: str | torch.device = "cpu") -> dict:
    """Protocol metrics (mAP5/10/20, AUC, P/R/F, median errors) of ``model`` on pairs.

    Args:
        xs: M arrays ``(N_i, 4)`` normalized correspondences; ys: M arrays ``(N_i,)``
            ground-truth distances; Rs: M ``(3, 3)``; ts: M ``(3,)``.
        batch_size: pairs per forward (pairs of equal N are batched together).
    Returns:
        the dict of ``bclfilter.bench.metrics.summarize``.
    """
    was_training = model.training
    model.eval()
    records: list[dict | None] = [None] * len(xs)
    by_n: dict[int, list[int]] = {}
    for i, x in enumerate(xs):
        by_n.setdefault(len(x), []).append(i)
    for _, idx in sorted(by_n.items()):
        for start in range(0, len(idx), batch_size):
            chunk = idx[start:start + batch_size]
            xb = torch.as_tensor(np.stack([xs[i] for i in chunk]), dtype=torch.float32,
                                 device=device)
            out = model(xb)
            E = out.E_hat.double().cpu().numpy()
            res = out.residuals.double().cpu().numpy()
            for j, i in enumerate(chunk):
                records[i] = pair_record(E[j], np.asarray(xs[i], np.float64), res[j],
                                         np.asarray(ys[i]), Rs[i], ts[i])
    model.train(was_training)
    return summarize(records)


def _iter_fields(pairs: Iterable, *names: str) -> list[list]:
    pairs = list(pairs)
    return [[getattr(p, n) for p in pairs] for n in names]


def evaluate_pairs(model: BCLNet, pairs: Iterable, **kw) -> dict:
    """``evaluate_network_only`` on objects with ``xs, ys, R, t`` attributes (e.g. the
    generators' ``GeneratedPair`` or the HDF5 reader's ``PairRecord``)."""
    xs, ys, Rs, ts = _iter_fields(pairs, "xs", "ys", "R", "t")
    return evaluate_network_only(model, xs, ys, Rs, ts, **kw)
