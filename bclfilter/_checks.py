"""Reliability checks shared by the public entry points (``bclfilter.api``, the CLI).

Kept out of ``api.py`` so that the boundary there stays a few calls long. Every function
raises ``ValueError`` / ``TypeError`` naming what was expected and what came, or returns a
plain value; none of them is public API.
"""

from __future__ import annotations

import numbers

import cv2
import numpy as np
import torch

#: Largest ``maxIters`` OpenCV accepts (a C ``int``).
MAX_ITERS = 2**31 - 1
#: Largest normalised coordinate (``|K^-1 x|``) accepted: a ray 89.99994 deg off the optical
#: axis. Beyond it no camera image lies, and float32 products inside the network's weighted
#: eight-point overflow (points offset by 1e30 px made ``torch.linalg.eigh`` fail).
MAX_NORMALISED = 1e6

_USAC_ENUMS = {
    "sampler": ("SAMPLING_UNIFORM", "SAMPLING_PROGRESSIVE_NAPSAC", "SAMPLING_NAPSAC",
                "SAMPLING_PROSAC"),
    "score": ("SCORE_METHOD_RANSAC", "SCORE_METHOD_MSAC", "SCORE_METHOD_MAGSAC",
              "SCORE_METHOD_LMEDS"),
    "loMethod": ("LOCAL_OPTIM_NULL", "LOCAL_OPTIM_INNER_LO", "LOCAL_OPTIM_INNER_AND_ITER_LO",
                 "LOCAL_OPTIM_GC", "LOCAL_OPTIM_SIGMA"),
    "neighborsSearch": ("NEIGH_FLANN_KNN", "NEIGH_GRID", "NEIGH_FLANN_RADIUS"),
    "final_polisher": ("NONE_POLISHER", "LSQ_POLISHER", "MAGSAC", "COV_POLISHER"),
}


def plain_array_input(name: str, value):
    """A tensor as a CPU numpy array, a masked array refused if anything is masked; other
    values unchanged (``np.asarray`` follows)."""
    if isinstance(value, torch.Tensor):
        if value.is_meta or value.layout != torch.strided:
            raise TypeError(f"{name} must be a dense tensor with data, got a "
                            f"{'meta' if value.is_meta else value.layout} tensor")
        value = value.detach().cpu()
        if value.is_floating_point() and value.dtype not in (torch.float32, torch.float64):
            value = value.float()  # float16 / bfloat16: numpy has no bfloat16
        return value.numpy()
    if isinstance(value, np.ma.MaskedArray) and np.ma.is_masked(value):
        raise ValueError(f"{name} is a masked array with {int(np.ma.count_masked(value))} "
                         f"masked entries; remove those points (they would be used unmasked)")
    return value


def max_iters(value) -> int:
    """``maxIters`` as an int in ``[1, 2**31 - 1]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"maxIters must be a whole number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not np.isfinite(v) or v != int(v) or not 1 <= v <= MAX_ITERS:
        raise ValueError(f"maxIters must be a whole number in [1, {MAX_ITERS}] (OpenCV's int), "
                         f"got {value!r}")
    return int(v)


def normalised_points(name: str, x: np.ndarray) -> np.ndarray:
    """``(N, 2)`` normalised points (after ``K^-1`` and undistortion): finite and within
    ``MAX_NORMALISED`` of the principal point."""
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} of {len(x)} points are NaN/inf after "
                         f"normalisation with the camera matrix and distortion coefficients "
                         f"(first at index {int(np.flatnonzero(bad)[0])}); check the "
                         f"distortion coefficients")
    far = np.abs(x).max(axis=1) > MAX_NORMALISED if len(x) else np.zeros(0, bool)
    if far.any():
        j = int(np.flatnonzero(far)[0])
        raise ValueError(f"{name}: {int(far.sum())} of {len(x)} points lie more than "
                         f"{MAX_NORMALISED:g} focal lengths from the principal point after "
                         f"normalisation (first at index {j}: {x[j].tolist()}); expected pixel "
                         f"coordinates of a camera image")
    return x


def writable_mask(mask, n: int) -> None:
    """The ``mask=`` output array: a writable numpy array of ``n`` elements."""
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"mask must be a numpy array to write into, got {type(mask).__name__}")
    if mask.size != n:
        raise ValueError(f"mask must have N = {n} elements, got shape {mask.shape}")
    if not mask.flags.writeable:
        raise ValueError("mask is read-only (flags.writeable is False); pass a writable array "
                         "or no mask")


def usac_params(params) -> None:
    """Every field of a ``cv2.UsacParams`` in range (OpenCV would silently fall back)."""
    for field, names in _USAC_ENUMS.items():
        allowed = {int(getattr(cv2, n)): n for n in names if hasattr(cv2, n)}
        value = int(getattr(params, field))
        if value not in allowed:
            raise ValueError(f"params.{field} must be one of "
                             f"{', '.join(f'cv2.{n} ({v})' for v, n in sorted(allowed.items()))}"
                             f", got {value}")
    if not 0.0 < float(params.confidence) < 1.0:
        raise ValueError(f"params.confidence must be in (0, 1), got {params.confidence}")
    if not (np.isfinite(params.threshold) and params.threshold > 0):
        raise ValueError(f"params.threshold must be positive and finite (pixels), got "
                         f"{params.threshold}")
    if int(params.maxIterations) < 1:
        raise ValueError(f"params.maxIterations must be >= 1, got {params.maxIterations}")
    for field in ("loIterations", "loSampleSize", "final_polisher_iterations"):
        if int(getattr(params, field)) < 0:
            raise ValueError(f"params.{field} must be >= 0, got {getattr(params, field)}")


def finite_model(model: torch.nn.Module) -> None:
    """All parameters and float buffers finite (a NaN weight makes every call fail)."""
    for name, t in [*model.named_parameters(), *model.named_buffers()]:
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ValueError(f"model tensor {name} holds NaN/inf values; load finite weights")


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
        x1n, x2n: ``(N, 2)`` normalised points. inliers: ``(N,)`` bool, under the returned E.
        threshold: normalised. support: ``(N,)`` bool, the estimator's own inliers (before the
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
