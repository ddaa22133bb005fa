"""Focal lengths from a COLMAP database's raw matches, before any verification or mapping.

For every matched pair, OpenCV's USAC_MAGSAC fits a fundamental matrix to the raw matches in
pixels; Bougnoux's formula (``bclfilter.geometry.bougnoux_focals``) turns it into the two
cameras' focal lengths, with each camera's principal point at COLMAP's guess (the image
centre). A camera's estimate is the median over its pairs. It is trusted only where enough
pairs give one and they agree (``FocalConfig``): near-degenerate motions (a scene seen
straight on, little rotation) give focal lengths that scatter widely, and then the camera
keeps COLMAP's guess and its verification.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bclfilter.geometry import bougnoux_focals

__all__ = ["FocalConfig", "estimate_focals"]


@dataclass(frozen=True)
class FocalConfig:
    """When a camera's pooled Bougnoux focal length is trusted.

    A pair contributes where its fundamental matrix has at least ``min_pair_inliers`` inliers
    (USAC_MAGSAC at ``threshold`` px); the camera needs ``min_estimates`` finite estimates whose
    median absolute deviation is at most ``max_spread`` of their median, and a median within
    ``[min_focal_ratio, max_focal_ratio] * max(width, height)``.
    """

    threshold: float = 1.0
    min_pair_inliers: int = 50
    min_estimates: int = 10
    max_spread: float = 0.1
    min_focal_ratio: float = 0.2
    max_focal_ratio: float = 5.0
    seed: int = 0

    def __post_init__(self):
        if not self.threshold > 0:
            raise ValueError(f"FocalConfig.threshold must be > 0 px, got {self.threshold!r}")
        if not 0 < self.max_spread:
            raise ValueError(f"FocalConfig.max_spread must be > 0, got {self.max_spread!r}")
        if self.min_estimates < 1 or self.min_pair_inliers < 8:
            raise ValueError(f"FocalConfig needs min_estimates >= 1 and min_pair_inliers >= 8, "
                             f"got {self.min_estimates!r}, {self.min_pair_inliers!r}")


def estimate_focals(db, config: FocalConfig = FocalConfig()) -> dict[int, dict]:
    """Per camera id of an open ``pycolmap.Database``: the pooled focal estimate.

    Returns ``{camera_id: {"focal": float | None, "trusted": bool, "estimates": int,
    "spread": float | None, "reason": str}}``; ``focal`` is the median over the camera's pairs
    (``None`` without any finite estimate), ``spread`` its relative median absolute deviation.
    """
    import pycolmap

    cameras = {int(c.camera_id): c for c in db.read_all_cameras()}
    images = {int(im.image_id): int(im.camera_id) for im in db.read_all_images()}
    keypoints: dict[int, np.ndarray] = {}

    def xy(image_id: int) -> np.ndarray:
        if image_id not in keypoints:
            keypoints[image_id] = np.asarray(db.read_keypoints(image_id), np.float64)[:, :2]
        return keypoints[image_id]

    def principal_point(cam) -> np.ndarray:
        # COLMAP's models keep (cx, cy) at these indices for every model with a principal point
        idx = cam.principal_point_idxs()
        return np.asarray([cam.params[i] for i in idx], np.float64)

    cv2.setRNGSeed(config.seed)
    per_camera: dict[int, list[float]] = {c: [] for c in cameras}
    pair_ids, counts = db.read_num_matches()
    for pid, count in zip(pair_ids, counts):
        if count < config.min_pair_inliers:
            continue
        i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(int(pid)))
        m = np.asarray(db.read_matches(i1, i2), np.int64).reshape(-1, 2)
        p1, p2 = xy(i1)[m[:, 0]], xy(i2)[m[:, 1]]
        F, mask = cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, config.threshold, 0.9999,
                                         10000)
        if F is None or F.shape != (3, 3) or int(mask.sum()) < config.min_pair_inliers:
            continue
        c1, c2 = images[i1], images[i2]
        f1, f2 = bougnoux_focals(F, principal_point(cameras[c1]),
                                 principal_point(cameras[c2]))
        per_camera[c1].append(f1)
        per_camera[c2].append(f2)

    out = {}
    for cid, values in per_camera.items():
        cam = cameras[cid]
        side = float(max(cam.width, cam.height))
        v = np.asarray(values, np.float64)
        v = v[np.isfinite(v)]
        entry = {"focal": None, "trusted": False, "estimates": int(len(v)), "spread": None}
        if len(v):
            med = float(np.median(v))
            spread = float(np.median(np.abs(v - med)) / med)
            entry.update(focal=med, spread=spread)
        if len(v) < config.min_estimates:
            entry["reason"] = (f"{len(v)} pair(s) gave a focal length (fewer than "
                               f"{config.min_estimates})")
        elif entry["spread"] > config.max_spread:
            entry["reason"] = (f"the pairs disagree: relative spread {entry['spread']:.3f} > "
                               f"{config.max_spread:g}")
        elif not config.min_focal_ratio * side <= entry["focal"] <= config.max_focal_ratio * side:
            entry["reason"] = (f"implausible focal length {entry['focal']:.1f} px for a "
                               f"{cam.width}x{cam.height} image")
        else:
            entry.update(trusted=True, reason=f"median of {len(v)} pairs' Bougnoux focal "
                                              f"lengths, spread {entry['spread']:.3f}")
        out[cid] = entry
    return out
