"""Robust essential-matrix estimators behind one small interface.

Every backend takes correspondences in NORMALIZED camera coordinates (``K^-1 [u, v, 1]``) and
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

from bclfilter.robust.base import EssentialBackend, EssentialEstimate
from bclfilter.robust.opencv import CV_METHODS, OpenCVBackend
from bclfilter.robust.poselib import NORMALIZED_CAMERA, PoseLibBackend, import_poselib

__all__ = ["BACKENDS", "NORMALIZED_CAMERA", "EssentialBackend", "EssentialEstimate",
           "OpenCVBackend", "PoseLibBackend", "get_backend", "import_poselib"]

BACKENDS = (*CV_METHODS, "POSELIB")


def get_backend(name: str, focal: float | None = None) -> EssentialBackend:
    """A backend by name: one of ``BACKENDS`` (OpenCV method names, or ``"POSELIB"``).

    ``focal``: mean focal length in pixels; OpenCV backends then run in the pixel-scaled
    frame (see :class:`OpenCVBackend`). PoseLib ignores it (its threshold is scale-aware).
    """
    key = str(name).upper()
    if key == "POSELIB":
        return PoseLibBackend()
    if key in CV_METHODS:
        return OpenCVBackend(key, focal=focal)
    raise ValueError(f"unknown estimator backend {name!r}; expected one of {list(BACKENDS)}")
