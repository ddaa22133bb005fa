"""AdaLAM (local affine consistency) on putative matches: kornia's filter, our glue.

AdaLAM (Cavalli et al. 2020) keeps a match when a local affine model, fitted around a confident
"seed" match, explains it; the local models use each keypoint's scale and orientation, which
BCLNet never sees. kornia implements it (``kornia.feature.adalam.AdalamFilter``); this module
only adapts the inputs a ``filter_matches`` caller has (``cv2.KeyPoint`` lists and DMatches)
to it:

    keep = adalam_mask(xy1, xy2, pairs, size1, size2, angle1, angle2, scores=ratio ** 2,
                       hw1=(h1, w1), hw2=(h2, w2))        # (M,) bool over the putative matches

Conventions (measured on Strecha in ``benchmarks/strecha_estimation.py``):

* kornia's filter expects one putative match per source keypoint; arbitrary ``(M, 2)`` index
  pairs (duplicates, or a ratio-filtered subset) are handed to it as ``M`` source rows, each
  row the matched keypoint of image 1, so every match is judged on its own.
* ``scores`` are kornia's: the squared Lowe ratio (smaller is better; seeds need
  ``< 0.8 ** 2``). When the caller has only the match distances (a ``DMatch`` list without a
  second neighbour), :func:`pseudo_ratio_scores` divides them by their 95th percentile, a
  stand-in for the second-neighbour distance; say so to the caller.
* Mutual nearest neighbours (kornia's seed condition) are computed WITHIN the given matches:
  a match is mutual when no other match to the same keypoint of image 2 is closer.
* ``cv2.KeyPoint.angle`` is clockwise in the image (y down) and kornia's AdaLAM compares
  orientation DIFFERENCES, so the sign convention cancels; ``size`` is the scale.
"""

from __future__ import annotations

import numpy as np

__all__ = ["adalam_mask", "image_size_from_K", "keypoint_frames", "keypoint_prior",
           "match_scores", "pseudo_ratio_scores"]


def keypoint_frames(kps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``list[cv2.KeyPoint]`` -> ``(xy (K, 2), size (K,), angle (K,))`` float64 arrays."""
    xy = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
    size = np.array([k.size for k in kps], np.float64)
    angle = np.array([k.angle for k in kps], np.float64)
    return xy, size, angle


def pseudo_ratio_scores(distances: np.ndarray) -> np.ndarray:
    """``(M,)`` match distances -> ``(M,)`` squared pseudo ratios ``(d / d95) ** 2``, ``d95``
    the 95th percentile (no second-neighbour distance available)."""
    d = np.asarray(distances, np.float64)
    ref = max(float(np.percentile(d, 95)), 1e-12) if d.size else 1.0
    return np.clip(d / ref, 0.0, None) ** 2


def _mutual_within(pairs: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """``(M,)`` bool: the match is the best-scored one among those sharing its image-2 index."""
    order = np.lexsort((scores, pairs[:, 1]))  # by image-2 index, then score
    first = np.ones(len(order), bool)
    first[1:] = pairs[order[1:], 1] != pairs[order[:-1], 1]
    out = np.zeros(len(pairs), bool)
    out[order[first]] = True
    return out


def adalam_mask(xy1, xy2, pairs, size1, size2, angle1, angle2, *, scores, hw1=None, hw2=None,
                config: dict | None = None) -> np.ndarray:
    """Which putative matches kornia's AdaLAM keeps.

    Args:
        xy1, xy2: ``(K1, 2)``, ``(K2, 2)`` keypoint positions in pixels.
        pairs: ``(M, 2)`` int index pairs ``[i1, i2]`` of the putative matches.
        size1, size2: ``(K1,)``, ``(K2,)`` keypoint scales (``cv2.KeyPoint.size``).
        angle1, angle2: ``(K1,)``, ``(K2,)`` orientations in degrees (``cv2.KeyPoint.angle``).
        scores: ``(M,)`` squared ratio scores, smaller is better (see the module docstring).
        hw1, hw2: image sizes ``(h, w)``; default: the keypoints' extent.
        config: overrides of ``kornia.feature.adalam.get_adalam_default_config()``.
    Returns:
        ``(M,)`` bool.
    """
    import torch
    from kornia.feature.adalam import AdalamFilter, get_adalam_default_config

    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    m = len(pairs)
    if m < 2:
        return np.zeros(m, bool)
    scores = np.asarray(scores, np.float64).reshape(-1)
    cfg = get_adalam_default_config()
    cfg["device"] = torch.device("cpu")
    cfg.update(config or {})

    def t(a, dtype=torch.float32):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)

    k1 = t(np.asarray(xy1, np.float64)[pairs[:, 0]])
    o1 = t(np.asarray(angle1, np.float64)[pairs[:, 0]])
    s1 = t(np.asarray(size1, np.float64)[pairs[:, 0]])
    mnn = torch.as_tensor(_mutual_within(pairs, scores))
    idx = AdalamFilter(cfg).filter_matches(
        k1, t(xy2), torch.as_tensor(pairs[:, 1]), t(scores), mnn=mnn,
        im1shape=None if hw1 is None else tuple(hw1[:2]),
        im2shape=None if hw2 is None else tuple(hw2[:2]), o1=o1, o2=t(angle2), s1=s1,
        s2=t(size2))
    keep = np.zeros(m, bool)
    rows = idx[:, 0].cpu().numpy() if len(idx) else np.zeros(0, np.int64)
    keep[rows] = True
    return keep


def match_scores(matches) -> tuple[np.ndarray, str]:
    """Squared ratio scores of a ``DMatch`` list or ``knnMatch`` list of lists, in the order
    ``bclfilter.api.core`` reads the matches (empty k-NN lists skipped).

    Returns:
        ``(scores (M,), kind)``: ``kind`` ``"ratio"`` when every list holds a second neighbour
        (``(d1 / d2) ** 2``), else ``"pseudo-ratio"`` (:func:`pseudo_ratio_scores` of the
        first distances).
    """
    import cv2

    first, second = [], []
    for m in matches:
        if isinstance(m, cv2.DMatch):
            first.append(m.distance)
            second.append(None)
        elif len(m):
            first.append(m[0].distance)
            second.append(m[1].distance if len(m) > 1 else None)
    d = np.asarray(first, np.float64)
    if second and all(s is not None for s in second):
        return (d / np.maximum(np.asarray(second, np.float64), 1e-12)) ** 2, "ratio"
    return pseudo_ratio_scores(d), "pseudo-ratio"


def image_size_from_K(K: np.ndarray) -> tuple[float, float]:
    """``(h, w)`` of an image whose principal point is its centre (OpenCV's pixel-centre
    convention): ``(2 cy + 1, 2 cx + 1)``. AdaLAM's neighbourhood radius scales with the image
    area; ``filter_matches`` gets no image size, and the keypoints' extent (kornia's default)
    underestimates it: Strecha gaps 5-6, plain NN, AdaLAM prefilter mAP5 92.0 with the true
    size, 88.0 with the extent (``benchmarks/estimation_experiments.py``)."""
    K = np.asarray(K, np.float64)
    return 2.0 * K[1, 2] + 1.0, 2.0 * K[0, 2] + 1.0


def keypoint_prior(kp1, kp2, matches, pairs: np.ndarray, hw1=None, hw2=None
                   ) -> tuple[np.ndarray, str] | None:
    """AdaLAM's mask over the matches when both keypoint lists are ``cv2.KeyPoint``s and the
    matches are ``DMatch``es (so scales, orientations and distances exist), else ``None``.

    Args:
        kp1, kp2: what the caller passed. matches: the caller's matches.
        pairs: ``(M, 2)`` index pairs as ``bclfilter.api.core`` parsed them.
        hw1, hw2: image sizes ``(h, w)`` (e.g. :func:`image_size_from_K`), or ``None``.
    Returns:
        ``(mask (M,) bool, how)`` with ``how`` naming the score kind, or ``None``.
    """
    import cv2

    def is_kps(k):
        return isinstance(k, (list, tuple)) and len(k) > 0 and isinstance(k[0], cv2.KeyPoint)

    if not (is_kps(kp1) and is_kps(kp2)) or not isinstance(matches, (list, tuple)):
        return None
    xy1, s1, a1 = keypoint_frames(kp1)
    xy2, s2, a2 = keypoint_frames(kp2)
    scores, kind = match_scores(matches)
    if len(scores) != len(pairs):
        return None
    return (adalam_mask(xy1, xy2, pairs, s1, s2, a1, a2, scores=scores, hw1=hw1, hw2=hw2),
            f"AdaLAM ({kind})")
