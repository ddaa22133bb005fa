"""When an estimate is accepted, and which points are its inliers: one rule for every path
(numpy and torch API, network only, guided estimators, fallback).

An inlier of ``E`` has squared Sampson distance (normalized coordinates) ``<= threshold ** 2``,
the test OpenCV's essential-matrix RANSAC applies to its own model, over ALL ``N`` points.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from bclfilter.geometry import essential_projection, sampson_distance

__all__ = ["degeneracy", "finalize", "msac_score", "rejection", "sampson_squared", "verify"]


def _squared(threshold: float) -> float:
    """``threshold ** 2`` as a float, ``inf`` where it overflows (a threshold of 1e300 px is
    accepted as OpenCV accepts it: every point is an inlier); ``**`` would raise there."""
    t = float(threshold)
    return t * t


def sampson_squared(E: np.ndarray, x1n: np.ndarray, x2n: np.ndarray) -> np.ndarray:
    """Squared Sampson distances ``(N,)`` of ``x1n, x2n (N, 2)`` (normalized) under ``E (3, 3)``."""
    x = torch.from_numpy(np.concatenate([x1n, x2n], axis=1).astype(np.float64))[None]
    return sampson_distance(x, torch.from_numpy(np.asarray(E, dtype=np.float64))[None])[0].numpy()


def verify(E: np.ndarray, x1n: np.ndarray, x2n: np.ndarray, threshold: float) -> np.ndarray:
    """OpenCV's inlier test for an essential matrix, over all points.

    Args:
        E: ``(3, 3)``. x1n, x2n: ``(N, 2)`` normalized points. threshold: normalized units.
    Returns:
        ``(N,)`` bool: squared Sampson distance ``<= threshold ** 2``.
    """
    return sampson_squared(E, x1n, x2n) <= _squared(threshold)


def msac_score(E: np.ndarray | None, x1n: np.ndarray, x2n: np.ndarray, threshold: float
               ) -> float:
    """MSAC cost of ``E`` on all points: ``sum(min(d_sampson^2, threshold^2))`` (lower is
    better; ``inf`` without a finite ``E``). The "never worse" selection compares models by it.

    Args:
        E: ``(3, 3)`` or ``None``. x1n, x2n: ``(N, 2)`` normalized. threshold: normalized.
    """
    if E is None or not np.all(np.isfinite(E)):
        return float("inf")
    d = sampson_squared(E, x1n, x2n)
    return float(np.minimum(d, _squared(threshold)).sum())


def rejection(E: np.ndarray | None, inliers: np.ndarray, x1n: np.ndarray, x2n: np.ndarray,
              min_inliers: int) -> str | None:
    """Why an estimate is degenerate, or ``None`` when it is accepted.

    Args:
        E: ``(3, 3)`` or ``None``. inliers: ``(N,)`` bool, its ``verify`` mask.
        x1n, x2n: ``(N, 2)`` normalized points. min_inliers: ``PipelineConfig.min_inliers``.
    Returns:
        The reason (for the ``fallback`` field and the warning), or ``None``.
    """
    if E is None:
        return "no essential matrix"
    if not np.all(np.isfinite(E)):
        return "non-finite essential matrix"
    if inliers.sum() < min_inliers:
        return f"only {int(inliers.sum())} verified inliers (< {min_inliers})"
    # repeated correspondences (the same match twice) do not constrain E more than once
    distinct = len(np.unique(np.concatenate([x1n[inliers], x2n[inliers]], axis=1), axis=0))
    if distinct < min_inliers:
        return f"the inliers are only {distinct} distinct correspondences (< {min_inliers})"
    return None


def degeneracy(x1n: np.ndarray, x2n: np.ndarray, inliers: np.ndarray,
               threshold: float, support: np.ndarray | None = None) -> str | None:
    """Why the geometry behind an estimate is degenerate, or ``None``.

    Looks at the inliers (all points when fewer than 5): spread below a tenth of the
    threshold (all points one location) or off-line spread below it (collinear) in either
    image; or the inliers explained by a ROTATION homography (the same view twice, pure
    rotation: the translation, hence E, is undetermined): 80 % of them, or all but fewer than
    5 (all points instead of the inliers where fewer than 8 support E). Coplanar scenes with
    translation are not flagged (E is determined up to OpenCV's usual two-fold ambiguity).

    Also degenerate: fewer than 5 inliers under the returned E (a five-point minimum).

    Args:
        x1n, x2n: ``(N, 2)`` normalized points. inliers: ``(N,)`` bool, under the returned E.
        threshold: normalized. support: ``(N,)`` bool, the estimator's own inliers (before the
            essential projection); default ``inliers``.
    """
    support = inliers if support is None else support | inliers
    sel = support if support.sum() >= 5 else np.ones(len(x1n), bool)
    a, b = x1n[sel], x2n[sel]
    tol = 0.1 * threshold
    for name, x in (("points1", a), ("points2", b)):
        rms = np.linalg.svd(x - x.mean(axis=0), compute_uv=False) / np.sqrt(len(x))
        if rms[0] <= tol:
            return f"all {len(x)} {name} of the support are (nearly) one location"
        if rms[1] <= tol:
            return f"the {len(x)} {name} of the support are collinear"
    if len(a) < 8:
        # too few supporting points to fit a homography to: ask whether a rotation explains
        # the data instead (found by the long fuzz profile: a pure rotation, 44 noiseless
        # points, and an E re-solved onto 6 of them went unflagged)
        a, b = x1n, x2n
    if len(a) >= 8:
        # in threshold units; USAC's sampler has a fixed seed, so this check is deterministic
        try:
            H, fit = cv2.findHomography(a / threshold, b / threshold, cv2.USAC_DEFAULT, 2.0)
        except cv2.error:  # e.g. fewer than 4 distinct points: the spread tests above apply
            H = fit = None
        if H is not None and np.isfinite(H).all() and fit is not None:
            S = np.diag([threshold, threshold, 1.0])
            H = S @ H @ np.linalg.inv(S)
            det = np.linalg.det(H)
            rotation = abs(det) > 1e-12 and np.linalg.norm(
                (H / np.cbrt(det)).T @ (H / np.cbrt(det)) - np.eye(3)) < 0.05
            # the translation rests on the support points OFF the rotation: fewer than five
            # (a five-point minimum) do not determine it, however few the rotation explains
            # (the same image twice with half outliers: 8 on it, 3 chance points off it)
            off = int(len(a) - np.count_nonzero(fit))
            if rotation and (fit.mean() >= 0.8 or off < 5):
                return ("zero parallax: the inliers fit a pure rotation (the same view twice or "
                        "a camera turning in place), so the translation and E are undetermined"
                        + ("" if fit.mean() >= 0.8 else
                           f" ({off} of the {len(a)} points tested lie off it, fewer than 5)"))
    if inliers.sum() < 5:
        return f"only {int(inliers.sum())} inliers support E (fewer than 5)"
    return None


def finalize(E: np.ndarray, support: np.ndarray, x1n: np.ndarray, x2n: np.ndarray,
             threshold: float) -> tuple[np.ndarray, np.ndarray, str | None]:
    """What every returned estimate goes through, in the numpy and the torch API alike:
    ``E`` projected onto the essential manifold, its inliers recomputed under the projected
    ``E`` (so mask and matrix agree), and the degeneracy check.

    Args:
        E: ``(3, 3)`` accepted estimate. support: ``(N,)`` bool, its inliers before the
            projection. x1n, x2n: ``(N, 2)`` normalized. threshold: normalized.
    Returns:
        ``(E (3, 3) float64, inliers (N,) bool, degenerate reason or None)``.
    """
    E = essential_projection(E)
    inliers = verify(E, x1n, x2n, threshold)
    return E, inliers, degeneracy(x1n, x2n, inliers, threshold, support)
