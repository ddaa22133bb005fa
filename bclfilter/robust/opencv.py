"""OpenCV's essential-matrix estimators (RANSAC, LMedS, the USAC family) as a backend."""

from __future__ import annotations

import time

import cv2
import numpy as np

from bclfilter.robust.base import EssentialEstimate, check_order, check_points, failure

__all__ = ["CV_METHODS", "OpenCVBackend"]

CV_METHODS = {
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
    """``cv2.findEssentialMat`` on normalized points.

    Args:
        method: an OpenCV method name (``CV_METHODS``).
        focal: when given (the mean focal length in pixels), OpenCV runs in a pixel-scaled
            frame: ``findEssentialMat(f * x1, f * x2, diag(f, f, 1), ..., f * threshold)``.
            That is the same geometry, but OpenCV 5's USAC estimators are not scale-invariant
            (on 40 generated pairs USAC_MAGSAC reached acc@5deg 0.60 on normalized input with
            ``K = I`` and 0.75 in this frame), and it is what a user calling OpenCV on pixel
            coordinates gets. The squared Sampson distance scales by exactly ``f ** 2``, so
            the inlier test is unchanged. Without ``focal``: ``K = I`` on normalized points.

    ``USAC_PROSAC`` samples in the given ``order`` (the points are re-ordered for the call and
    the mask mapped back); the other methods ignore ``order``.
    """

    def __init__(self, method: str = "USAC_MAGSAC", focal: float | None = None):
        if method not in CV_METHODS:
            raise ValueError(f"unknown OpenCV method {method!r}; expected one of "
                             f"{sorted(CV_METHODS)}")
        if focal is not None and not (np.isfinite(focal) and focal > 0):
            raise ValueError(f"focal must be a positive finite number of pixels, got {focal!r}")
        self.name = method
        self.flag = CV_METHODS[method]
        self.focal = None if focal is None else float(focal)

    def _samples_in_order(self) -> bool:
        return self.name == "USAC_PROSAC"

    def _find(self, p1, p2, K, threshold, prob, max_iters):
        """One ``cv2.findEssentialMat`` call in the chosen frame: ``(E, mask)``."""
        return cv2.findEssentialMat(p1, p2, K, self.flag, prob, threshold, int(max_iters))

    def estimate(self, x1, x2, threshold, *, prob=0.999, max_iters=1000, order=None):
        x1, x2 = check_points(x1, x2)
        n = len(x1)
        t0 = time.perf_counter()
        if n < 5:
            return failure(self.name, n, f"needs at least 5 correspondences, got {n}", t0)
        perm = None
        if order is not None and self._samples_in_order():
            perm = check_order(order, n)
            x1, x2 = x1[perm], x2[perm]
        f = self.focal or 1.0
        try:
            E, mask = self._find(np.ascontiguousarray(x1 * f), np.ascontiguousarray(x2 * f),
                                 np.diag([f, f, 1.0]), float(threshold) * f, prob, max_iters)
        except cv2.error as exc:  # e.g. the 5-point polynomial solver on degenerate samples
            return failure(self.name, n, f"cv2.error: {str(exc).strip()}", t0)
        if E is None or mask is None or E.shape[0] < 3:
            return failure(self.name, n, "no model found", t0)
        E = np.asarray(E[:3], dtype=np.float64)  # several solutions come stacked (3k, 3)
        inliers = mask.reshape(-1).astype(bool)
        if perm is not None:
            back = np.empty_like(inliers)
            back[perm] = inliers
            inliers = back
        if not np.all(np.isfinite(E)):
            return failure(self.name, n, "non-finite essential matrix", t0)
        return EssentialEstimate(E, inliers, self.name, True, None, time.perf_counter() - t0)
