"""PoseLib's LO-RANSAC (5-point, Sampson-error bundle adjustment) as a backend."""

from __future__ import annotations

import time

import numpy as np

from bclfilter.geometry import essential_from_pose
from bclfilter.robust.base import EssentialEstimate, check_order, check_points, failure

__all__ = ["NORMALIZED_CAMERA", "POSELIB_INSTALL", "PoseLibBackend", "import_poselib"]

POSELIB_INSTALL = "pip install poselib==2.0.5 (a core dependency of bclfilter)"


def import_poselib():
    """``poselib``, or an ImportError that names the install."""
    try:
        import poselib
    except ImportError as exc:
        raise ImportError(f"bclfilter's default estimator needs PoseLib, which is not "
                          f"importable ({exc}): {POSELIB_INSTALL}") from exc
    return poselib


#: PoseLib's pinhole camera for normalized coordinates (focal 1, principal point 0).
NORMALIZED_CAMERA = {"model": "PINHOLE", "width": 2, "height": 2,
                     "params": [1.0, 1.0, 0.0, 0.0]}


class PoseLibBackend:
    """``poselib.estimate_relative_pose`` (LO-RANSAC, 5-point, Sampson-error bundle
    adjustment of the final model on its inliers) on normalized points.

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
        x1, x2 = check_points(x1, x2)
        n = len(x1)
        t0 = time.perf_counter()
        if n < 5:
            return failure(self.name, n, f"needs at least 5 correspondences, got {n}", t0)
        perm = None
        if order is not None:
            perm = check_order(order, n)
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
            pose, info = self._poselib.estimate_relative_pose(x1, x2, NORMALIZED_CAMERA,
                                                              NORMALIZED_CAMERA, opts, {})
        except Exception as exc:  # noqa: BLE001 - report any solver failure, never crash
            return failure(self.name, n, f"{type(exc).__name__}: {exc}", t0)
        inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
        if inliers.shape != (n,) or not inliers.any():
            return failure(self.name, n, "no model found", t0)
        if perm is not None:
            back = np.empty_like(inliers)
            back[perm] = inliers
            inliers = back
        R = np.asarray(pose.R, dtype=np.float64)
        t = np.asarray(pose.t, dtype=np.float64).reshape(3)
        t = t / max(np.linalg.norm(t), 1e-300)
        E = essential_from_pose(R, t)
        return EssentialEstimate(E / np.linalg.norm(E), inliers, self.name, True, None,
                                 time.perf_counter() - t0, R=R, t=t,
                                 iterations=int(info.get("iterations", 0)))
