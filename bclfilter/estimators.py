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

__all__ = ["BACKENDS", "NORMALISED_CAMERA", "POSELIB_INSTALL", "EssentialBackend",
           "EssentialEstimate", "OpenCVBackend", "PoseLibBackend", "essential_from_Rt",
           "get_backend", "import_poselib"]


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
        R, t: ``(3, 3)`` and unit ``(3,)`` relative pose (``X2 = R X1 + t``) when the backend
            estimates a pose (PoseLib), else ``None``.
        iterations: RANSAC iterations the backend reports, or ``None``.
    """

    E: np.ndarray | None
    inliers: np.ndarray
    backend: str
    ok: bool
    error: str | None
    seconds: float
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    iterations: int | None = None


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
    "USAC_PARALLEL": cv2.USAC_PARALLEL,
}


class OpenCVBackend:
    """``cv2.findEssentialMat`` on normalised points.

    Args:
        method: an OpenCV method name (``_CV_METHODS``).
        focal: when given (the mean focal length in pixels), OpenCV runs in a pixel-scaled
            frame: ``findEssentialMat(f * x1, f * x2, diag(f, f, 1), ..., f * threshold)``.
            That is the same geometry, but OpenCV 5's USAC estimators are not scale-invariant
            (on 40 generated pairs USAC_MAGSAC reached acc@5deg 0.60 on normalised input with
            ``K = I`` and 0.75 in this frame), and it is what a user calling OpenCV on pixel
            coordinates gets. The squared Sampson distance scales by exactly ``f ** 2``, so
            the inlier test is unchanged. Without ``focal``: ``K = I`` on normalised points.

    ``USAC_PROSAC`` samples in the given ``order`` (the points are re-ordered for the call and
    the mask mapped back); the other methods ignore ``order``.
    """

    def __init__(self, method: str = "USAC_MAGSAC", focal: float | None = None):
        if method not in _CV_METHODS:
            raise ValueError(f"unknown OpenCV method {method!r}; expected one of "
                             f"{sorted(_CV_METHODS)}")
        if focal is not None and not (np.isfinite(focal) and focal > 0):
            raise ValueError(f"focal must be a positive finite number of pixels, got {focal!r}")
        self.name = method
        self.flag = _CV_METHODS[method]
        self.focal = None if focal is None else float(focal)

    def _samples_in_order(self) -> bool:
        return self.name == "USAC_PROSAC"

    def _find(self, p1, p2, K, threshold, prob, max_iters):
        """One ``cv2.findEssentialMat`` call in the chosen frame: ``(E, mask)``."""
        return cv2.findEssentialMat(p1, p2, K, self.flag, prob, threshold, int(max_iters))

    def estimate(self, x1, x2, threshold, *, prob=0.999, max_iters=1000, order=None):
        x1, x2 = _check_points(x1, x2)
        n = len(x1)
        t0 = time.perf_counter()
        if n < 5:
            return _failure(self.name, n, f"needs at least 5 correspondences, got {n}", t0)
        perm = None
        if order is not None and self._samples_in_order():
            perm = np.asarray(order, dtype=np.int64)
            if perm.shape != (n,) or not np.array_equal(np.sort(perm), np.arange(n)):
                raise ValueError(f"order must be a permutation of range({n})")
            x1, x2 = x1[perm], x2[perm]
        f = self.focal or 1.0
        try:
            E, mask = self._find(np.ascontiguousarray(x1 * f), np.ascontiguousarray(x2 * f),
                                 np.diag([f, f, 1.0]), float(threshold) * f, prob, max_iters)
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


POSELIB_INSTALL = "pip install poselib==2.0.5 (a core dependency of bclfilter)"


def import_poselib():
    """``poselib``, or an ImportError that names the install."""
    try:
        import poselib
    except ImportError as exc:
        raise ImportError(f"bclfilter's default estimator needs PoseLib, which is not "
                          f"importable ({exc}): {POSELIB_INSTALL}") from exc
    return poselib


#: PoseLib's pinhole camera for normalised coordinates (focal 1, principal point 0).
NORMALISED_CAMERA = {"model": "PINHOLE", "width": 2, "height": 2,
                     "params": [1.0, 1.0, 0.0, 0.0]}


def essential_from_Rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``[t]_x R`` with unit Frobenius norm (``x2^T E x1 = 0`` for ``X2 = R X1 + t``)."""
    t = np.asarray(t, np.float64).reshape(3)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ np.asarray(R, np.float64)
    return E / max(np.linalg.norm(E), 1e-300)


class PoseLibBackend:
    """``poselib.estimate_relative_pose`` (LO-RANSAC, 5-point, Sampson-error bundle
    adjustment of the final model on its inliers) on normalised points.

    With ``order`` (best first), PoseLib samples progressively in that order
    (``progressive_sampling``, PROSAC-style). ``max_iters`` bounds the iterations
    (``None``: PoseLib's own bounds, 1000 to 100000); ``min_iters`` (default PoseLib's 1000, or
    ``max_iters`` if smaller) lets a well-ordered run stop early. The pose is returned in
    ``R``, ``t``. PoseLib is a core dependency (``poselib==2.0.5``).
    """

    name = "POSELIB"

    def __init__(self, min_iters: int | None = None):
        self._poselib = import_poselib()
        self.min_iters = min_iters

    def estimate(self, x1, x2, threshold, *, prob=0.999, max_iters=1000, order=None):
        x1, x2 = _check_points(x1, x2)
        n = len(x1)
        t0 = time.perf_counter()
        if n < 5:
            return _failure(self.name, n, f"needs at least 5 correspondences, got {n}", t0)
        perm = None
        if order is not None:
            perm = np.asarray(order, dtype=np.int64)
            if perm.shape != (n,) or not np.array_equal(np.sort(perm), np.arange(n)):
                raise ValueError(f"order must be a permutation of range({n})")
            x1, x2 = np.ascontiguousarray(x1[perm]), np.ascontiguousarray(x2[perm])
        opts = {"max_epipolar_error": float(threshold), "success_prob": float(prob),
                "progressive_sampling": perm is not None}
        if max_iters is not None:
            opts["max_iterations"] = int(max_iters)
            opts["max_prosac_iterations"] = int(max_iters)
            opts["min_iterations"] = min(int(max_iters), 1000)
        if self.min_iters is not None:
            opts["min_iterations"] = min(int(self.min_iters), opts.get("max_iterations", 10**9))
        try:
            pose, info = self._poselib.estimate_relative_pose(x1, x2, NORMALISED_CAMERA,
                                                              NORMALISED_CAMERA, opts, {})
        except Exception as exc:  # noqa: BLE001 - report any solver failure, never crash
            return _failure(self.name, n, f"{type(exc).__name__}: {exc}", t0)
        inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
        if inliers.shape != (n,) or not inliers.any():
            return _failure(self.name, n, "no model found", t0)
        if perm is not None:
            back = np.empty_like(inliers)
            back[perm] = inliers
            inliers = back
        R = np.asarray(pose.R, dtype=np.float64)
        t = np.asarray(pose.t, dtype=np.float64).reshape(3)
        t = t / max(np.linalg.norm(t), 1e-300)
        return EssentialEstimate(essential_from_Rt(R, t), inliers, self.name, True, None,
                                 time.perf_counter() - t0, R=R, t=t,
                                 iterations=int(info.get("iterations", 0)))


BACKENDS = (*_CV_METHODS, "POSELIB")


def get_backend(name: str, focal: float | None = None) -> EssentialBackend:
    """A backend by name: one of ``BACKENDS`` (OpenCV method names, or ``"POSELIB"``).

    ``focal``: mean focal length in pixels; OpenCV backends then run in the pixel-scaled
    frame (see :class:`OpenCVBackend`). PoseLib ignores it (its threshold is scale-aware).
    """
    key = str(name).upper()
    if key == "POSELIB":
        return PoseLibBackend()
    if key in _CV_METHODS:
        return OpenCVBackend(key, focal=focal)
    raise ValueError(f"unknown estimator backend {name!r}; expected one of {list(BACKENDS)}")
