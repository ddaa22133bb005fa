"""Robust essential-matrix estimators behind one small interface.

Every backend takes correspondences in NORMALISED camera coordinates (``K^-1 [u, v, 1]``) and
a threshold in the same units, so one call works for two different cameras. Convert a pixel
threshold with ``threshold_px / f`` (``f`` the mean focal length), as OpenCV does inside
``cv2.findEssentialMat``.

    est = get_backend("USAC_MAGSAC").estimate(x1, x2, threshold=1.0 / 800)
    est.E         # (3, 3) float64, or None when the backend failed
    est.inliers   # (N,) bool
    est.ok, est.error, est.seconds

A backend never raises for a numerical failure (OpenCV's RANSAC can throw from its polynomial
solver on real data): it returns ``ok=False`` with the message in ``error``. It raises only
for a bad call (shapes, unknown backend, optional package missing).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

__all__ = ["BACKENDS", "EssentialBackend", "EssentialEstimate", "OpenCVBackend",
           "PoseLibBackend", "get_backend"]


@dataclass
class EssentialEstimate:
    """What a backend returns for one pair of ``N`` correspondences.

    Attributes:
        E: ``(3, 3)`` float64 essential matrix (``x2^T E x1 = 0``), or ``None`` on failure.
        inliers: ``(N,)`` bool, the backend's own inlier set (all False on failure).
        backend: the backend's name.
        ok: False when the backend failed or found no model.
        error: why it failed, else None.
        seconds: wall time of the call.
    """

    E: np.ndarray | None
    inliers: np.ndarray
    backend: str
    ok: bool
    error: str | None
    seconds: float


class EssentialBackend(Protocol):
    name: str

    def estimate(self, x1: np.ndarray, x2: np.ndarray, threshold: float, *,
                 prob: float = 0.999, max_iters: int = 1000,
                 order: np.ndarray | None = None) -> EssentialEstimate:
        """``x1``, ``x2``: ``(N, 2)`` normalised points; ``threshold`` in normalised units;
        ``order``: optional ``(N,)`` quality ranking (best first) for samplers that use it."""
        ...


def _check_points(x1, x2) -> tuple[np.ndarray, np.ndarray]:
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if x1.ndim != 2 or x1.shape[1] != 2 or x1.shape != x2.shape:
        raise ValueError(f"expected x1 and x2 of the same shape (N, 2), got {x1.shape} and "
                         f"{x2.shape}")
    return np.ascontiguousarray(x1), np.ascontiguousarray(x2)


def _failure(name: str, n: int, error: str, t0: float) -> EssentialEstimate:
    return EssentialEstimate(None, np.zeros(n, bool), name, False, error,
                             time.perf_counter() - t0)


_CV_METHODS = {
    "RANSAC": cv2.RANSAC,
    "LMEDS": cv2.LMEDS,
    "USAC_DEFAULT": cv2.USAC_DEFAULT,
    "USAC_MAGSAC": cv2.USAC_MAGSAC,
    "USAC_PROSAC": cv2.USAC_PROSAC,
    "USAC_ACCURATE": cv2.USAC_ACCURATE,
    "USAC_FAST": cv2.USAC_FAST,
}


class OpenCVBackend:
    """``cv2.findEssentialMat`` with an identity camera on normalised points.

    ``USAC_PROSAC`` samples in the given ``order`` (the points are re-ordered for the call and
    the mask mapped back); the other methods ignore ``order``.
    """

    def __init__(self, method: str = "USAC_MAGSAC"):
        if method not in _CV_METHODS:
            raise ValueError(f"unknown OpenCV method {method!r}; expected one of "
                             f"{sorted(_CV_METHODS)}")
        self.name = method
        self.flag = _CV_METHODS[method]

    def estimate(self, x1, x2, threshold, *, prob=0.999, max_iters=1000, order=None):
        x1, x2 = _check_points(x1, x2)
        n = len(x1)
        t0 = time.perf_counter()
        if n < 5:
            return _failure(self.name, n, f"needs at least 5 correspondences, got {n}", t0)
        perm = None
        if order is not None and self.name == "USAC_PROSAC":
            perm = np.asarray(order, dtype=np.int64)
            if sorted(perm.tolist()) != list(range(n)):
                raise ValueError(f"order must be a permutation of range({n})")
            x1, x2 = x1[perm], x2[perm]
        try:
            E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), method=self.flag, prob=prob,
                                           threshold=float(threshold), maxIters=int(max_iters))
        except cv2.error as exc:  # e.g. the 5-point polynomial solver on degenerate samples
            return _failure(self.name, n, f"cv2.error: {str(exc).strip()}", t0)
        if E is None or mask is None or E.shape[0] < 3:
            return _failure(self.name, n, "no model found", t0)
        E = np.asarray(E[:3], dtype=np.float64)  # several solutions come stacked (3k, 3)
        inliers = mask.reshape(-1).astype(bool)
        if perm is not None:
            back = np.empty_like(inliers)
            back[perm] = inliers
            inliers = back
        if not np.all(np.isfinite(E)):
            return _failure(self.name, n, "non-finite essential matrix", t0)
        return EssentialEstimate(E, inliers, self.name, True, None, time.perf_counter() - t0)


class PoseLibBackend:
    """``poselib.estimate_relative_pose`` (LO-RANSAC, 5-point) on normalised points.

    PoseLib is an optional extra (``pip install bclfilter[poselib]``, pinned ``poselib==2.0.5``).
    """

    name = "POSELIB"

    def __init__(self):
        try:
            import poselib
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("the POSELIB backend needs PoseLib: pip install "
                              "'bclfilter[poselib]' (poselib==2.0.5)") from exc
        self._poselib = poselib

    def estimate(self, x1, x2, threshold, *, prob=0.999, max_iters=1000, order=None):
        x1, x2 = _check_points(x1, x2)
        n = len(x1)
        t0 = time.perf_counter()
        if n < 5:
            return _failure(self.name, n, f"needs at least 5 correspondences, got {n}", t0)
        cam = {"model": "PINHOLE", "width": 2, "height": 2, "params": [1.0, 1.0, 0.0, 0.0]}
        opts = {"max_epipolar_error": float(threshold), "success_prob": float(prob),
                "max_iterations": int(max_iters)}
        try:
            pose, info = self._poselib.estimate_relative_pose(x1, x2, cam, cam, opts, {})
        except Exception as exc:  # noqa: BLE001 - report any solver failure, never crash
            return _failure(self.name, n, f"{type(exc).__name__}: {exc}", t0)
        inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
        if inliers.shape != (n,) or not inliers.any():
            return _failure(self.name, n, "no model found", t0)
        R = np.asarray(pose.R, dtype=np.float64)
        t = np.asarray(pose.t, dtype=np.float64).reshape(3)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        E = tx @ R
        E = E / max(np.linalg.norm(E), 1e-300)
        return EssentialEstimate(E, inliers, self.name, True, None, time.perf_counter() - t0)


BACKENDS = (*_CV_METHODS, "POSELIB")


def get_backend(name: str) -> EssentialBackend:
    """A backend by name: one of ``BACKENDS`` (OpenCV method names, or ``"POSELIB"``)."""
    key = str(name).upper()
    if key == "POSELIB":
        return PoseLibBackend()
    if key in _CV_METHODS:
        return OpenCVBackend(key)
    raise ValueError(f"unknown estimator backend {name!r}; expected one of {list(BACKENDS)}")
