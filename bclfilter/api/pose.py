"""A relative-pose call shaped like PoseLib's: options in, ``(R, t, info)`` out.

    R, t, info = bclfilter.estimate_relative_pose(p1, p2, K1, K2, threshold=1.0)
    info["inliers"], info["num_inliers"], info["E"], info["backend"], info["fallback"]

Inside: ``find_essential_bcl`` (BCLNet, then the refinement, the final inliers over all
points), then ``cv2.recoverPose`` (the cheirality check) on those final inliers in normalized
coordinates. Cameras are ``(3, 3)`` matrices or PoseLib / COLMAP camera dicts
(``{"model": "PINHOLE", "width": w, "height": h, "params": [fx, fy, cx, cy]}``; models
``SIMPLE_PINHOLE``, ``PINHOLE``, ``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``, whose distortion is
undone with ``cv2.undistortPoints``). Unknown options raise (PoseLib's style, no silent
ignore).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["OPTIONS", "estimate_relative_pose"]

#: Every option with its default.
OPTIONS: dict[str, Any] = {
    "threshold": 1.0,      # inlier threshold in pixels (PoseLib: max_epipolar_error)
    "refine": "method",    # robust estimator after the network: find_essential_bcl's default
                           # ("method"), a name ("magsac", "poselib", ...), None: network only
    "prob": 0.999,         # confidence (PoseLib: success_prob)
    "max_iters": 10000,    # most robust iterations (PoseLib: max_iterations)
    "model": None,         # a BCLNet / load_exported(...); default the shipped weights
    "device": None,        # where the network runs
}
_ALIASES = {"max_epipolar_error": "threshold", "success_prob": "prob",
            "max_iterations": "max_iters"}


def _camera(name: str, cam) -> tuple[np.ndarray, np.ndarray | None]:
    """``(3, 3)`` matrix or a camera dict -> ``(K (3, 3), distortion or None)``."""
    if not isinstance(cam, Mapping):
        return cam, None
    model = cam.get("model")
    params = np.asarray(cam.get("params", ()), dtype=np.float64).reshape(-1)
    sizes = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8}
    if model not in sizes:
        raise ValueError(f"{name}['model'] must be one of {sorted(sizes)}, got {model!r}")
    if params.size != sizes[model]:
        raise ValueError(f"{name}: a {model} camera has {sizes[model]} params, got "
                         f"{params.size}")
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        f, cx, cy = params[:3]
        fx = fy = f
        dist = {"SIMPLE_PINHOLE": None, "SIMPLE_RADIAL": [params[3], 0, 0, 0],
                "RADIAL": [params[3], params[4], 0, 0]}[model]
    else:
        fx, fy, cx, cy = params[:4]
        dist = None if model == "PINHOLE" else list(params[4:8])
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, None if dist is None else np.asarray(dist, dtype=np.float64)


def estimate_relative_pose(points1, points2, camera1, camera2=None, **options
                           ) -> tuple[np.ndarray | None, np.ndarray | None, dict]:
    """Relative pose ``X2 = R X1 + t`` of two views from pixel correspondences.

    Args:
        points1, points2: ``(N, 2)`` pixel coordinates (``N >= 5``).
        camera1, camera2: ``(3, 3)`` camera matrices or camera dicts (module docstring);
            ``camera2`` defaults to ``camera1``.
        **options: any of ``OPTIONS`` (``threshold``, ``refine``, ``prob``, ``max_iters``,
            ``model``, ``device``; PoseLib's ``max_epipolar_error``, ``success_prob``,
            ``max_iterations`` are accepted as aliases).

    Returns:
        ``(R (3, 3), t (3,), info)``: float64, ``t`` of unit length (``None, None`` when no
        essential matrix was found); ``info`` a dict: ``E`` ``(3, 3)``, ``inliers`` ``(N,)``
        bool (the final inliers of E), ``num_inliers``, ``pose_inliers`` ``(N,)`` bool (those
        also in front of both cameras), ``num_pose_inliers``, ``backend``, ``fallback``,
        ``probabilities`` ``(N,)``, ``timings``, ``options`` (what was used).

    Raises:
        TypeError: an unknown option (the message lists the known ones).
        ValueError / TypeError: bad points or cameras (as ``find_essential_bcl``).
    """
    from bclfilter.api.core import find_essential_bcl
    from bclfilter.geometry import recover_pose

    opts = dict(OPTIONS)
    for key, value in options.items():
        key = _ALIASES.get(key, key)
        if key not in OPTIONS:
            raise TypeError(f"estimate_relative_pose got an unknown option {key!r}; known: "
                            f"{sorted(OPTIONS)} (and PoseLib's {sorted(_ALIASES)})")
        opts[key] = value
    K1, d1 = _camera("camera1", camera1)
    K2, d2 = _camera("camera2", camera1 if camera2 is None else camera2)
    common = dict(refine=opts["refine"], model=opts["model"],
                  device=opts["device"], return_info=True, threshold=opts["threshold"],
                  prob=opts["prob"])
    if d1 is None and d2 is None:
        E, mask, info = find_essential_bcl(points1, points2, K1, cameraMatrix2=K2,
                                           maxIters=opts["max_iters"], **common)
    else:
        zero = np.zeros(4)
        E, mask, info = find_essential_bcl(points1, points2, K1,
                                           d1 if d1 is not None else zero, K2,
                                           d2 if d2 is not None else zero,
                                           maxIters=opts["max_iters"], **common)
    inliers = mask.reshape(-1) > 0
    out = {"E": E, "inliers": inliers, "num_inliers": int(inliers.sum()),
           "backend": info["backend"], "fallback": info["fallback"],
           "probabilities": info["probabilities"], "timings": info["timings"],
           "options": opts, "pose_inliers": np.zeros_like(inliers), "num_pose_inliers": 0}
    if E is None or inliers.sum() < 5:
        return None, None, out
    from bclfilter.api.checks import normalize_pixels, point_pair

    p1, p2 = point_pair(points1, points2)
    x1 = normalize_pixels(p1, np.asarray(K1, float), d1)
    x2 = normalize_pixels(p2, np.asarray(K2, float), d2)
    R, t, good, n_good = recover_pose(E, x1, x2, mask=inliers)
    out.update(pose_inliers=good & inliers, num_pose_inliers=int((good & inliers).sum()))
    return R, t, out
