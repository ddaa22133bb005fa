"""Input checks of the public boundary (``bclfilter.api``, the CLI, ``bclfilter.colmap``).

Every function raises ``ValueError`` / ``TypeError`` naming what was expected and what came,
or returns the checked value in the form the pipeline takes (float64 ``(N, 2)`` points, a
``(3, 3)`` camera matrix, a backend name). The library below the boundary checks nothing more.
"""

from __future__ import annotations

import inspect
import math
import numbers
import os

import cv2
import numpy as np
import torch

from bclfilter.geometry import normalize_keypoints


class BCLFilterWarning(UserWarning):
    """The filter ran without the network (no weights), fell back, or found no model."""


#: Largest ``maxIters`` OpenCV accepts (a C ``int``).
MAX_ITERS = 2**31 - 1
#: Largest normalized coordinate (``|K^-1 x|``) accepted: a ray 89.99994 deg off the optical
#: axis. Beyond it no camera image lies, and float32 products inside the network's weighted
#: eight-point overflow (points offset by 1e30 px made ``torch.linalg.eigh`` fail).
MAX_NORMALIZED = 1e6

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


def normalized_points(name: str, x: np.ndarray) -> np.ndarray:
    """``(N, 2)`` normalized points (after ``K^-1`` and undistortion): finite and within
    ``MAX_NORMALIZED`` of the principal point."""
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} of {len(x)} points are NaN/inf after "
                         f"normalization with the camera matrix and distortion coefficients "
                         f"(first at index {int(np.flatnonzero(bad)[0])}); check the "
                         f"distortion coefficients")
    far = np.abs(x).max(axis=1) > MAX_NORMALIZED if len(x) else np.zeros(0, bool)
    if far.any():
        j = int(np.flatnonzero(far)[0])
        raise ValueError(f"{name}: {int(far.sum())} of {len(x)} points lie more than "
                         f"{MAX_NORMALIZED:g} focal lengths from the principal point after "
                         f"normalization (first at index {j}: {x[j].tolist()}); expected pixel "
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


_METHODS = {
    cv2.RANSAC: "RANSAC", cv2.LMEDS: "LMEDS", cv2.USAC_DEFAULT: "USAC_DEFAULT",
    cv2.USAC_MAGSAC: "USAC_MAGSAC", cv2.USAC_PROSAC: "USAC_PROSAC",
    cv2.USAC_ACCURATE: "USAC_ACCURATE", cv2.USAC_FAST: "USAC_FAST",
    cv2.USAC_PARALLEL: "USAC_PARALLEL",
}
_ALIASES = {"MAGSAC": "USAC_MAGSAC", "PROSAC": "USAC_PROSAC", "USAC": "USAC_DEFAULT",
            "ACCURATE": "USAC_ACCURATE", "FAST": "USAC_FAST", "PARALLEL": "USAC_PARALLEL"}
_BACKEND_NAMES = (*_METHODS.values(), "POSELIB")
_DIST_SIZES = (0, 4, 5, 8, 12, 14)


#: Warnings point at the first frame outside this directory (the caller's code).
_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep


def caller_stacklevel() -> int:
    """``stacklevel`` for ``warnings.warn`` that points at the first frame outside bclfilter."""
    frame, level = inspect.currentframe(), 1
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    return level - 1


def numeric_array(name: str, value, expected: str) -> np.ndarray:
    """``value`` as a real-number array; ``expected`` words the error."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be {expected} of real numbers, got {type(value).__name__}")
    value = plain_array_input(name, value)
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise ValueError(f"{name} must be {expected}, got a ragged or unconvertible "
                         f"{type(value).__name__}: {exc}") from None
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be {expected} of real numbers (float32 or float64), got "
                        f"dtype {arr.dtype}")
    return arr


def points(name: str, value) -> np.ndarray:
    """``(N, 2)``, ``(N, 1, 2)`` or ``(1, N, 2)`` real numbers -> ``(N, 2)`` float64."""
    arr = numeric_array(name, value, "an (N, 2) or (N, 1, 2) array")
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 2)
    elif arr.ndim == 3 and arr.shape[1:] == (1, 2):
        arr = arr[:, 0]
    elif arr.ndim == 3 and arr.shape[0] == 1 and arr.shape[2] == 2:
        arr = arr[0]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) or (N, 1, 2), got {arr.shape}")
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(f"{name} must be finite: {int(bad.sum())} of {len(arr)} points are NaN "
                         f"or inf (first at index {int(np.flatnonzero(bad)[0])})")
    return arr


def point_pair(points1, points2, n_min: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Two ``(N, 2)`` float64 point sets of one length ``N >= n_min``."""
    p1, p2 = points("points1", points1), points("points2", points2)
    if len(p1) != len(p2):
        raise ValueError(f"points1 and points2 must hold the same number of points, got "
                         f"{len(p1)} and {len(p2)}")
    if len(p1) < n_min:
        raise ValueError(f"an essential matrix needs at least {n_min} correspondences, got "
                         f"{len(p1)}")
    return p1, p2


def camera_matrix(name: str, value) -> np.ndarray:
    """A finite, invertible ``(3, 3)`` float64 camera matrix with non-zero focal lengths."""
    K = numeric_array(name, value, "a (3, 3) camera matrix").astype(np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {K.shape}")
    if not np.isfinite(K).all():
        raise ValueError(f"{name} must be finite, got {K.tolist()}")
    s = np.linalg.svd(K, compute_uv=False)
    if s[-1] <= s[0] * 1e-12:
        raise ValueError(f"{name} must be an invertible camera matrix, got a singular one "
                         f"(singular values {s.tolist()}): {K.tolist()}")
    if K[0, 0] == 0 or K[1, 1] == 0:
        raise ValueError(f"{name} needs non-zero focal lengths fx = K[0, 0], fy = K[1, 1], got "
                         f"{K[0, 0]} and {K[1, 1]}")
    return K


def dist_coeffs(name: str, value) -> np.ndarray | None:
    """OpenCV distortion coefficients ``(k,)`` float64, or ``None`` when absent or all zero."""
    if value is None:
        return None
    d = numeric_array(name, value, "a vector of 4, 5, 8, 12 or 14 distortion coefficients")
    d = d.astype(np.float64).reshape(-1)
    if d.size not in _DIST_SIZES:
        raise ValueError(f"{name} must hold 0, 4, 5, 8, 12 or 14 coefficients (OpenCV's "
                         f"models), got {d.size}")
    if not np.isfinite(d).all():
        raise ValueError(f"{name} must be finite, got {d.tolist()}")
    return d if d.any() else None


def positive(name: str, value, *, integer: bool = False, below_one: bool = False) -> float:
    """A positive finite real (``int`` with ``integer``; in ``(0, 1)`` with ``below_one``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0 or (below_one and v >= 1):
        rng = "in (0, 1)" if below_one else "positive and finite"
        raise ValueError(f"{name} must be {rng}, got {value!r}")
    if integer:
        if v != int(v):
            raise ValueError(f"{name} must be a whole number, got {value!r}")
        return int(v)
    return v


def normalize_pixels(points: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """``(N, 2)`` pixels -> ``(N, 2)`` normalized (``K^-1``, lens distortion undone)."""
    if dist is not None:
        return cv2.undistortPoints(np.ascontiguousarray(points).reshape(-1, 1, 2), K,
                                   dist).reshape(-1, 2).astype(np.float64)
    # the one normalization of the package (bclfilter.geometry), in float64
    return normalize_keypoints(np.asarray(points, np.float64), np.asarray(K, np.float64))


def mean_focal(K1: np.ndarray, K2: np.ndarray) -> float:
    """Mean of the four focal lengths: the pixel-to-normalized threshold scale, as OpenCV."""
    return float(np.mean(np.abs([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])))


def backend_name(value, what: str) -> str:
    """An OpenCV flag (``cv2.USAC_MAGSAC``) or a name (``"magsac"``) -> the backend's name."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        if int(value) not in _METHODS:
            names = {v: k for k, v in _METHODS.items()}
            raise ValueError(f"{what} must be one of the OpenCV flags "
                             f"{', '.join(f'cv2.{n} ({names[n]})' for n in names)}, got "
                             f"{value!r}")
        return _METHODS[int(value)]
    if isinstance(value, str):
        key = value.upper().replace("CV2.", "")
        key = _ALIASES.get(key, key)
        if key not in _BACKEND_NAMES:
            raise ValueError(f"{what} must name a backend, one of {list(_BACKEND_NAMES)} (or "
                             f"'magsac', 'prosac'), got {value!r}")
        return key
    raise TypeError(f"{what} must be an OpenCV flag (e.g. cv2.USAC_MAGSAC) or a backend name, "
                    f"got {type(value).__name__} {value!r}")


def match_scores(name: str, scores, n: int) -> np.ndarray:
    """The matcher's ``(N,)`` confidence per match (higher is better), finite floats."""
    s = numeric_array(name, scores, f"an (N,) array of match confidences (N = {n})")
    s = s.astype(np.float64).reshape(-1) if s.ndim in (1, 2) and s.size == n else s
    if s.shape != (n,):
        raise ValueError(f"{name} must have one confidence per correspondence, shape ({n},), "
                         f"got shape {np.shape(scores)}")
    if not np.isfinite(s).all():
        raise ValueError(f"{name} must be finite, got {int((~np.isfinite(s)).sum())} "
                         f"NaN or inf value(s)")
    return s
