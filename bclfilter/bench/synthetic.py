"""Seeded geometric generator of two-view correspondence sets with exact ground truth.

The generator builds a small piecewise-planar scene (ground / facades / walls / random
planes, plus free-floating points), two random pinhole cameras and a relative motion, and
then synthesises putative SIFT-like matches: clustered image-1 keypoints back-projected onto
the scene and re-projected into image 2 (inliers), plus three kinds of outliers:

* ``1`` *uniform*: kp1 is a real image-1 keypoint, kp2 is uniform in image 2;
* ``2`` *near-miss*: a true match whose kp2 is displaced by 5-50 px in a random direction;
* ``3`` *locally consistent*: a spatial cluster of image-1 points all mapped into image 2 by
  ONE wrong homography (a shifted, slightly warped copy of the patch: the repeated-texture
  failure). They agree with each other but not with the epipolar geometry.

Everything is vectorised in numpy (loops only over pairs, planes, retries).

Conventions
-----------
* Pixels: OpenCV convention, keypoints lie in ``[0, w-1] x [0, h-1]``.
* Motion: ``X2 = R @ X1 + t_raw`` maps camera-1 coordinates to camera-2 coordinates;
  ``t = t_raw / |t_raw|`` is stored (unit norm) and ``baseline = |t_raw|`` in scene units.
* ``E = [t]_x R`` so that ``x2^T E x1 = 0`` for normalized homogeneous points
  ``x1 = K1^-1 [u1, v1, 1]``, ``x2 = K2^-1 [u2, v2, 1]``.
* ``ys`` is the squared symmetric epipolar distance in normalized coordinates
  (see :func:`symmetric_epipolar_distance`); the conventional training label is
  ``ys < 1e-4``.

Public API
----------
``SyntheticConfig`` (frozen dataclass), ``GeneratedPair`` (dataclass),
``generate_pair(rng, config)``, ``generate_pairs(seed, count, config)``,
``sample_batch(rng, batch_size, config)``, ``symmetric_epipolar_distance(x1, x2, E)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from bclfilter import geometry as _geometry
from bclfilter.bench.hdf5 import PairRecord

__all__ = [
    "INLIER",
    "LOCAL_CONSISTENT",
    "NEAR_MISS",
    "OUTLIER_KIND_NAMES",
    "UNIFORM",
    "GeneratedPair",
    "SyntheticConfig",
    "SyntheticGenerationError",
    "essential_from_motion",
    "normalize",
    "sample_fov",
    "generate_pair",
    "generate_pairs",
    "rotation_angle_deg",
    "sample_batch",
    "symmetric_epipolar_distance",
]

INLIER = 0
UNIFORM = 1
NEAR_MISS = 2
LOCAL_CONSISTENT = 3
OUTLIER_KIND_NAMES = {INLIER: "inlier", UNIFORM: "uniform", NEAR_MISS: "near_miss",
                      LOCAL_CONSISTENT: "local_consistent"}

_EPS = 1e-15
_SCENES = ("outdoor", "indoor", "mixed", "object")
_MOTIONS = ("forward", "sideways", "mixed")
_FOV_SAMPLING = ("uniform", "log_focal")

# Scene-dependent defaults used for config fields left at ``None``.
_PRESETS: dict[str, dict[str, Any]] = {
    # Photo collections of landmarks: different cameras, wide baselines with the second
    # camera mostly re-aiming at the scene, larger rotations, deep scenes.
    "outdoor": {
        "baseline_ratio_range": (0.03, 0.5),
        "motion_mix": (0.15, 0.55, 0.30),
        "depth_range": (2.0, 50.0),
        "same_camera_prob": 0.2,
        "fixation_prob": 0.8,
        "rotation_power": 1.5,
    },
    # Indoor video: one camera, small baselines, mostly small rotations, shallower scenes.
    "indoor": {
        "baseline_ratio_range": (0.02, 0.3),
        "motion_mix": (0.40, 0.35, 0.25),
        "depth_range": (1.5, 25.0),
        "same_camera_prob": 1.0,
        "fixation_prob": 0.4,
        "rotation_power": 2.5,
    },
    # An object on a turntable / a camera orbiting an object: one or two boxes in front of an
    # empty background (no points off the object), camera 2 on a circle about a (mostly
    # vertical) axis through the object, looking at it. baseline_ratio_range and motion_mix
    # are not used by the orbit motion (its angle is ``orbit_deg_range``).
    "object": {
        "baseline_ratio_range": (0.05, 1.0),
        "motion_mix": (1.0, 0.0, 0.0),
        "depth_range": (0.2, 40.0),
        "same_camera_prob": 0.9,
        "fixation_prob": 1.0,
        "rotation_power": 1.0,
    },
}


class SyntheticGenerationError(RuntimeError):
    """Raised when a pair cannot reach the requested size after the bounded retries."""


# ----------------------------------------------------------------------------- config


def _reject_unknown_keys(init):
    @functools.wraps(init)
    def wrapper(self, *args, **kwargs):
        unknown = sorted(set(kwargs) - set(_config_field_names()))
        if unknown:
            raise ValueError(
                f"SyntheticConfig: unknown key(s) {unknown}; valid keys are "
                f"{sorted(_config_field_names())}")
        init(self, *args, **kwargs)

    return wrapper


@functools.cache
def _config_field_names() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(SyntheticConfig))


def _as_tuple(value):
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_as_tuple(v) for v in value)
    return value


@dataclass(frozen=True)
class SyntheticConfig:
    """Configuration of the synthetic generator (immutable, hashable).

    Fields set to ``None`` take the value of the scene preset (``'outdoor'`` / ``'indoor'`` /
    ``'object'``; ``'mixed'`` picks indoor or outdoor per pair with ``indoor_prob``).
    Unknown keys (constructor, :meth:`from_dict`, :meth:`replace`) raise ``ValueError``.
    """

    n_points: int = 2000
    #: fixed inlier ratio in [0, 1]; when ``None`` drawn uniformly from ``inlier_ratio_range``
    inlier_ratio: float | None = None
    inlier_ratio_range: tuple[float, float] = (0.02, 0.8)
    #: fixed Gaussian pixel noise sigma (both keypoints); ``None`` -> uniform in the range
    noise_px: float | None = None
    noise_px_range: tuple[float, float] = (0.3, 2.0)
    #: relative weights of (uniform, near-miss, locally-consistent) outliers
    outlier_mix: tuple[float, float, float] = (0.4, 0.3, 0.3)
    #: ``None`` -> outlier counts follow ``outlier_mix`` exactly (to rounding); a float c ->
    #: per-pair proportions ~ Dirichlet(c * mix)
    outlier_mix_concentration: float | None = None
    near_miss_px: tuple[float, float] = (5.0, 50.0)
    #: points per locally-consistent patch, patch Gaussian radius, shift of the wrong copy
    patch_size_range: tuple[int, int] = (8, 40)
    patch_sigma_px: tuple[float, float] = (6.0, 30.0)
    patch_shift_px: tuple[float, float] = (30.0, 250.0)
    #: the wrong copy of a patch centre must violate E by at least this symmetric epipolar
    #: distance (normalized, like ``ys``); 0 also allows lies that slide along the epipolar line
    patch_min_ys: float = 1e-3
    scene: str = "outdoor"
    indoor_prob: float = 0.5
    # cameras
    image_sizes: tuple[tuple[int, int], ...] = ((640, 480), (1024, 768), (800, 600), (1280, 720))
    portrait_prob: float = 0.15
    fov_deg_range: tuple[float, float] = (40.0, 100.0)
    #: ``'uniform'``: FOV uniform in ``fov_deg_range``; ``'log_focal'``: focal length
    #: log-uniform over the range (narrow fields of view as common as wide ones)
    fov_sampling: str = "uniform"
    aspect_range: tuple[float, float] = (0.95, 1.05)
    principal_offset_frac: float = 0.05
    same_camera_prob: float | None = None
    # motion
    max_rotation_deg: float = 30.0
    #: camera 2 also rolls about its optical axis by U(-a, a) degrees (0: off, no draw);
    #: on top of ``max_rotation_deg``
    inplane_rotation_deg: float = 0.0
    #: scene ``'object'``: orbit angle of camera 2 about the object, degrees (either sign)
    orbit_deg_range: tuple[float, float] = (5.0, 60.0)
    rotation_power: float | None = None
    fixation_prob: float | None = None
    baseline_ratio_range: tuple[float, float] | None = None
    #: relative weights of (forward, sideways, mixed) translation directions
    motion_mix: tuple[float, float, float] | None = None
    # scene
    depth_range: tuple[float, float] | None = None
    n_planes_range: tuple[int, int] = (2, 6)
    free_point_frac_range: tuple[float, float] = (0.0, 0.3)
    # keypoint layout in image 1
    n_clusters_range: tuple[int, int] = (4, 40)
    cluster_sigma_frac: tuple[float, float] = (0.02, 0.12)
    uniform_kp_frac_range: tuple[float, float] = (0.05, 0.35)
    # sampling machinery
    oversample: float = 1.6
    max_retries: int = 12
    shuffle: bool = True
    label_threshold: float = 1e-4

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _as_tuple(getattr(self, f.name)))
        self._validate()

    # -- construction helpers ------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SyntheticConfig:
        """Build from a mapping; unknown keys raise ``ValueError`` naming them."""
        if not isinstance(d, Mapping):
            raise TypeError(f"SyntheticConfig.from_dict expects a mapping, got {type(d)!r}")
        return cls(**dict(d))

    @classmethod
    def preset(cls, scene: str, **overrides) -> SyntheticConfig:
        """Config with the scene-specific defaults of ``scene`` filled in explicitly."""
        if scene not in _PRESETS:
            raise ValueError(f"unknown preset {scene!r}; choose from {sorted(_PRESETS)}")
        values = dict(_PRESETS[scene])
        values["scene"] = scene
        values.update(overrides)
        return cls(**values)

    def replace(self, **changes) -> SyntheticConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    # -- validation -----------------------------------------------------------------
    def _validate(self):
        def rng_ok(name, lo_min=None, hi_max=None, positive=False):
            v = getattr(self, name)
            if v is None:
                return
            if len(v) != 2 or not (v[0] <= v[1]):
                raise ValueError(f"SyntheticConfig.{name} must be (lo, hi) with lo <= hi, got {v}")
            if lo_min is not None and v[0] < lo_min:
                raise ValueError(f"SyntheticConfig.{name} lower bound must be >= {lo_min}")
            if hi_max is not None and v[1] > hi_max:
                raise ValueError(f"SyntheticConfig.{name} upper bound must be <= {hi_max}")
            if positive and v[0] <= 0:
                raise ValueError(f"SyntheticConfig.{name} must be positive, got {v}")

        if int(self.n_points) != self.n_points or self.n_points < 1:
            raise ValueError(
                f"SyntheticConfig.n_points must be a positive int, got {self.n_points}")
        if self.inlier_ratio is not None and not 0.0 <= self.inlier_ratio <= 1.0:
            raise ValueError(
                f"SyntheticConfig.inlier_ratio must be in [0, 1], got {self.inlier_ratio}")
        rng_ok("inlier_ratio_range", 0.0, 1.0)
        if self.noise_px is not None and self.noise_px < 0:
            raise ValueError("SyntheticConfig.noise_px must be >= 0")
        rng_ok("noise_px_range", 0.0)
        if len(self.outlier_mix) != 3 or min(self.outlier_mix) < 0 or sum(self.outlier_mix) <= 0:
            raise ValueError("SyntheticConfig.outlier_mix must be 3 non-negative weights, sum > 0")
        if self.outlier_mix_concentration is not None and self.outlier_mix_concentration <= 0:
            raise ValueError("SyntheticConfig.outlier_mix_concentration must be > 0")
        rng_ok("near_miss_px", 0.0)
        rng_ok("patch_size_range", 1)
        rng_ok("patch_sigma_px", positive=True)
        rng_ok("patch_shift_px", 0.0)
        if self.patch_min_ys < 0:
            raise ValueError("SyntheticConfig.patch_min_ys must be >= 0")
        if self.scene not in _SCENES:
            raise ValueError(f"SyntheticConfig.scene must be one of {_SCENES}, got {self.scene!r}")
        for name in ("indoor_prob", "portrait_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SyntheticConfig.{name} must be in [0, 1]")
        if len(self.image_sizes) == 0 or any(len(s) != 2 or min(s) < 8 for s in self.image_sizes):
            raise ValueError("SyntheticConfig.image_sizes must be a non-empty list of (w, h)")
        rng_ok("fov_deg_range", positive=True, hi_max=170.0)
        if self.fov_sampling not in _FOV_SAMPLING:
            raise ValueError(f"SyntheticConfig.fov_sampling must be one of {_FOV_SAMPLING}, "
                             f"got {self.fov_sampling!r}")
        if not 0.0 <= self.inplane_rotation_deg <= 180.0:
            raise ValueError("SyntheticConfig.inplane_rotation_deg must be in [0, 180], got "
                             f"{self.inplane_rotation_deg}")
        rng_ok("orbit_deg_range", 0.0, 179.0)
        rng_ok("aspect_range", positive=True)
        if not 0.0 <= self.principal_offset_frac < 0.5:
            raise ValueError("SyntheticConfig.principal_offset_frac must be in [0, 0.5)")
        for name in ("same_camera_prob", "fixation_prob"):
            v = getattr(self, name)
            if v is not None and not 0.0 <= v <= 1.0:
                raise ValueError(f"SyntheticConfig.{name} must be in [0, 1]")
        if not 0.0 <= self.max_rotation_deg <= 180.0:
            raise ValueError("SyntheticConfig.max_rotation_deg must be in [0, 180]")
        if self.rotation_power is not None and self.rotation_power <= 0:
            raise ValueError("SyntheticConfig.rotation_power must be > 0")
        rng_ok("baseline_ratio_range", positive=True)
        if self.motion_mix is not None and (
                len(self.motion_mix) != 3 or min(self.motion_mix) < 0 or sum(self.motion_mix) <= 0):
            raise ValueError("SyntheticConfig.motion_mix must be 3 non-negative weights, sum > 0")
        rng_ok("depth_range", positive=True)
        rng_ok("n_planes_range", 2)
        rng_ok("free_point_frac_range", 0.0, 1.0)
        rng_ok("n_clusters_range", 1)
        rng_ok("cluster_sigma_frac", positive=True)
        rng_ok("uniform_kp_frac_range", 0.0, 1.0)
        if self.oversample < 1.0:
            raise ValueError("SyntheticConfig.oversample must be >= 1")
        if self.max_retries < 1:
            raise ValueError("SyntheticConfig.max_retries must be >= 1")


SyntheticConfig.__init__ = _reject_unknown_keys(SyntheticConfig.__init__)


# ----------------------------------------------------------------------------- output


@dataclass
class GeneratedPair:
    """One generated image pair with exact ground truth, ``N`` correspondences: what the
    synthetic generator here and the rendered one (``weights_tools.data.rendered``) return.
    Fields a generator does not produce are ``None``.

    Attributes:
        kp1, kp2: ``(N, 2)`` float64 pixel keypoints in image 1 / image 2.
        K1, K2: ``(3, 3)`` float64 intrinsics. size1, size2: ``(w, h)`` image sizes.
        R: ``(3, 3)``, t: ``(3,)`` unit, with ``X2 = R X1 + baseline * t``.
        E: ``(3, 3)`` ground-truth essential matrix ``[t]_x R``.
        xs: ``(N, 4)`` normalized ``[x1, y1, x2, y2]`` (``K1^-1`` / ``K2^-1``).
        ys: ``(N,)`` squared symmetric epipolar distance under ``E`` (inlier if < 1e-4).
        inlier_ratio: the generator's own inlier fraction: by construction (synthetic,
            ``is_inlier``), or of ``ys < 1e-4`` (rendered, where matching decides).
        baseline: ``|t_raw|`` in scene units; baseline_ratio: baseline / scene depth.
        scene: the scene kind ('outdoor', 'indoor', 'object'; 'street', 'room', 'facade').
        Synthetic only:
        is_inlier: ``(N,)`` bool, inlier by construction (``outlier_kind == 0``).
        outlier_kind: ``(N,)`` int8: 0 inlier, 1 uniform, 2 near-miss, 3 locally consistent.
        patch_id: ``(N,)`` int32 index into ``patch_H`` for kind-3 points, -1 otherwise.
        points3d: ``(N, 3)`` scene point (camera 1) of inliers and near-misses, else NaN.
        patch_H: ``(P, 3, 3)`` pixel homographies 1 -> 2 of the locally consistent patches.
        noise_px: Gaussian keypoint noise (pixels). motion: 'forward' | 'sideways' | 'mixed'
            | 'orbit'.
        Rendered only:
        ratios: ``(N,)`` Lowe ratio of each match. mutuals: ``(N,)`` bool, mutual nearest
            neighbour. kp2_true: ``(N, 2)`` where kp1's scene point projects in view 2 (NaN
            where it sees no surface); gt_visible: ``(N,)`` bool, inside and not occluded.
        images: ``(img1, img2)`` uint8 grayscale when asked for, else ``None``.
        meta: per-pair sampling details.
    """

    kp1: np.ndarray
    kp2: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    size1: tuple[int, int]
    size2: tuple[int, int]
    R: np.ndarray
    t: np.ndarray
    E: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    inlier_ratio: float
    baseline: float
    baseline_ratio: float
    scene: str
    is_inlier: np.ndarray | None = None
    outlier_kind: np.ndarray | None = None
    patch_id: np.ndarray | None = None
    points3d: np.ndarray | None = None
    patch_H: np.ndarray | None = None
    noise_px: float | None = None
    motion: str | None = None
    ratios: np.ndarray | None = None
    mutuals: np.ndarray | None = None
    kp2_true: np.ndarray | None = None
    gt_visible: np.ndarray | None = None
    images: tuple[np.ndarray, np.ndarray] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.kp1.shape[0])

    def labels(self, threshold: float = 1e-4) -> np.ndarray:
        """``(N,)`` bool ground-truth labels ``ys < threshold``."""
        return self.ys < threshold

    def label_disagreement(self, threshold: float = 1e-4) -> float:
        """Fraction of correspondences where ``is_inlier`` != ``ys < threshold`` (synthetic)."""
        return float(np.mean(self.labels(threshold) != self.is_inlier))

    def to_record(self) -> PairRecord:
        """The pair in the OANet HDF5 layout (absolute principal points, focal ``(fx, fy)``)."""
        return PairRecord(
            xs=self.xs, ys=self.ys, R=self.R, t=self.t, ratios=self.ratios,
            mutuals=None if self.mutuals is None else self.mutuals.astype(np.float32),
            cx1=self.K1[0, 2], cy1=self.K1[1, 2], cx2=self.K2[0, 2], cy2=self.K2[1, 2],
            f1=np.array([self.K1[0, 0], self.K1[1, 1]]),
            f2=np.array([self.K2[0, 0], self.K2[1, 1]]))


# ----------------------------------------------------------------------------- geometry


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotvec_to_R(rv: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rv))
    if theta < 1e-15:
        return np.eye(3)
    k = _skew(rv / theta)
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def _R_to_rotvec(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = math.acos(c)
    if theta < 1e-12:
        return np.zeros(3)
    if math.pi - theta < 1e-6:  # near pi: axis from the symmetric part
        w, v = np.linalg.eigh((R + R.T) / 2.0)
        return v[:, np.argmax(w)] * theta
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return axis / (2.0 * math.sin(theta)) * theta


def rotation_angle_deg(R: np.ndarray) -> float:
    """Rotation angle of a rotation matrix, in degrees."""
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def essential_from_motion(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``E = [t]_x R`` with ``t`` scaled to unit length (``bclfilter.geometry``)."""
    t = np.asarray(t, dtype=np.float64)
    return _geometry.essential_from_pose(np.asarray(R, dtype=np.float64), t / np.linalg.norm(t))


def _lin(a: np.ndarray, m: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """``a @ m.T (+ b)`` for a tiny inner dimension, by broadcasting.

    Avoids BLAS, whose thread start-up dominates these (M, 2|3) x (2|3, k) products.
    """
    out = a[:, 0:1] * m[:, 0]
    for i in range(1, a.shape[1]):
        out += a[:, i:i + 1] * m[:, i]
    if b is not None:
        out += b
    return out


def symmetric_epipolar_distance(x1: np.ndarray, x2: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Squared symmetric epipolar distance of normalized points under ``E`` (numpy, float64).

    ``(x2^T E x1)^2 * (1 / ((E x1)_0^2 + (E x1)_1^2 + eps)
    + 1 / ((E^T x2)_0^2 + (E^T x2)_1^2 + eps))``
    with ``x1, x2`` of shape (N, 2) (inhomogeneous normalized coordinates) and eps = 1e-15;
    returns (N,). Computed by :func:`bclfilter.geometry.symmetric_epipolar_distance` (one
    definition for the labels, the network's verification step and the benchmarks).
    """
    x = np.concatenate([np.asarray(x1, dtype=np.float64).reshape(-1, 2),
                        np.asarray(x2, dtype=np.float64).reshape(-1, 2)], axis=1)
    E = torch.from_numpy(np.ascontiguousarray(E, dtype=np.float64))[None]
    return _geometry.symmetric_epipolar_distance(torch.from_numpy(x)[None], E, _EPS)[0].numpy()


def normalize(kp: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(N, 2)`` pixels -> ``(N, 2)`` float64 normalized (``bclfilter.geometry``)."""
    return _geometry.normalize_keypoints(np.asarray(kp, np.float64), np.asarray(K, np.float64))


def _project(X: np.ndarray, K: np.ndarray) -> np.ndarray:
    z = X[:, 2:3]
    return _lin(X[:, :2] / z, K[:2, :2], K[:2, 2])


def _inside(uv: np.ndarray, size: tuple[int, int], margin: float = 0.0) -> np.ndarray:
    w, h = size
    return ((uv[:, 0] >= margin) & (uv[:, 0] <= w - 1 - margin)
            & (uv[:, 1] >= margin) & (uv[:, 1] <= h - 1 - margin))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_unit(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    return _unit(rng.standard_normal(3 if n is None else (n, 3)))


def _loguniform(rng, lo, hi, size=None):
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size))


# ----------------------------------------------------------------------------- scene


@dataclass
class _Planes:
    """Rectangular planar patches: centre c, unit normal n, in-plane axes u, v, half sizes."""

    n: np.ndarray
    c: np.ndarray
    u: np.ndarray
    v: np.ndarray
    hu: np.ndarray
    hv: np.ndarray

    @classmethod
    def build(cls, items: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, float]]):
        c = np.array([it[0] for it in items], dtype=np.float64)
        n = _unit(np.array([it[1] for it in items], dtype=np.float64))
        u0 = np.array([it[2] for it in items], dtype=np.float64)
        u = _unit(u0 - np.sum(u0 * n, axis=1, keepdims=True) * n)
        v = np.cross(n, u)
        hu = np.array([it[3] for it in items], dtype=np.float64)
        hv = np.array([it[4] for it in items], dtype=np.float64)
        return cls(n, c, u, v, hu, hv)

    def rotated(self, Rw: np.ndarray) -> _Planes:
        return _Planes(self.n @ Rw.T, self.c @ Rw.T, self.u @ Rw.T, self.v @ Rw.T,
                       self.hu, self.hv)

    def ray_cast(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Smallest positive ``s`` with ``origin + s * dirs`` on a patch (inf if none)."""
        P = len(self.hu)
        basis = np.concatenate([self.n, self.u, self.v])       # (3P, 3)
        o = (origin[None, :] - self.c)                         # (P, 3)
        on = np.einsum("pi,pi->p", o, self.n)
        ou = np.einsum("pi,pi->p", o, self.u)
        ov = np.einsum("pi,pi->p", o, self.v)
        D = _lin(dirs, basis)                                  # (M, 3P)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.divide(-on, D[:, :P])
        # parallel rays give inf / nan: the comparisons below reject them
        with np.errstate(invalid="ignore"):
            ok = np.abs(ou + s * D[:, P:2 * P]) <= self.hu
            ok &= np.abs(ov + s * D[:, 2 * P:]) <= self.hv
            ok &= s > 1e-9
        s[~ok] = np.inf
        return s.min(axis=1)


def _outdoor_scene(rng: np.random.Generator, n_planes: int) -> _Planes:
    """Ground + vertical facades + random planes, world frame: x right, y down, z forward."""
    h = rng.uniform(1.5, 4.0)  # camera height above ground
    items = [(np.array([0.0, h, 60.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
              150.0, 150.0)]
    n_facades = int(rng.integers(1, n_planes))  # >= 1
    for _ in range(n_facades):
        az = rng.uniform(-0.6, 0.6)
        dist = _loguniform(rng, 6.0, 40.0)
        yaw = az + rng.uniform(-1.0, 1.0)
        height = rng.uniform(4.0, 30.0)
        width = rng.uniform(8.0, 60.0)
        c = np.array([dist * math.sin(az), h - height / 2.0, dist * math.cos(az)])
        n = np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])
        u = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
        items.append((c, n, u, width / 2.0, height / 2.0))
    for _ in range(n_planes - 1 - n_facades):
        d = _unit(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.5), 1.0]))
        c = d * _loguniform(rng, 3.0, 25.0)
        n = _unit(-d + 0.8 * _random_unit(rng))
        items.append((c, n, _random_unit(rng), rng.uniform(1.0, 8.0), rng.uniform(1.0, 8.0)))
    return _Planes.build(items)


def _indoor_scene(rng: np.random.Generator, n_planes: int) -> _Planes:
    """A room around the camera (floor, front wall, optional side walls / ceiling) + furniture."""
    s = rng.uniform(1.5, 2.5)  # scene units per "metre"
    h = s * rng.uniform(1.0, 1.8)
    ceil = h - s * rng.uniform(2.4, 3.5)
    front = s * rng.uniform(2.5, 9.0)
    left, right = s * rng.uniform(1.2, 5.0), s * rng.uniform(1.2, 5.0)
    big = 60.0
    floor_ = (np.array([0.0, h, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
              big, big)
    wall = (np.array([0.0, 0.0, front]), np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]),
            big, big)
    optional = [
        (np.array([-left, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
         big, big),
        (np.array([right, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
         big, big),
        (np.array([0.0, ceil, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
         big, big),
    ]
    for _ in range(3):  # furniture: tables, shelves, boxes at random orientation
        d = _unit(np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.5), 1.0]))
        c = d * rng.uniform(0.3, 0.85) * front
        n = _unit(-d + 0.9 * _random_unit(rng))
        optional.append((c, n, _random_unit(rng), s * rng.uniform(0.3, 1.2),
                         s * rng.uniform(0.3, 1.2)))
    pick = rng.choice(len(optional), size=min(n_planes - 2, len(optional)), replace=False)
    return _Planes.build([floor_, wall] + [optional[i] for i in pick])


def _object_scene(rng: np.random.Generator) -> _Planes:
    """One or two closed boxes (six faces each) in front of camera 1; nothing else.

    Rays that miss the object see nothing (an empty background: no keypoints there).
    """
    dist = _loguniform(rng, 0.8, 12.0)
    centre = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), 1.0]) * dist
    items = []
    for b in range(int(rng.integers(1, 3))):
        half = dist * rng.uniform(0.06, 0.22, 3)
        Rb = _rotvec_to_R(_random_unit(rng) * rng.uniform(0.0, math.pi))
        c = centre + (0.0 if b == 0 else 1.0) * Rb @ (half * rng.uniform(-1.0, 1.0, 3))
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            for sign in (-1.0, 1.0):
                items.append((c + sign * half[i] * Rb[:, i], sign * Rb[:, i], Rb[:, j],
                              half[j], half[k]))
    return _Planes.build(items)


def _camera_tilt(rng: np.random.Generator, scene: str) -> np.ndarray:
    """World -> camera-1 rotation (yaw about y, pitch about x, roll about z)."""
    yaw = rng.uniform(-0.5, 0.5) if scene == "indoor" else rng.uniform(-0.2, 0.2)
    pitch = math.radians(rng.uniform(-15.0, 15.0))
    roll = math.radians(rng.uniform(-8.0, 8.0))
    return (_rotvec_to_R(np.array([0.0, 0.0, roll])) @ _rotvec_to_R(np.array([pitch, 0.0, 0.0]))
            @ _rotvec_to_R(np.array([0.0, yaw, 0.0])))


# ----------------------------------------------------------------------------- cameras


def sample_fov(rng: np.random.Generator, fov_deg_range, sampling: str) -> float:
    """A horizontal field of view in radians (one uniform draw for either sampling)."""
    lo, hi = (math.radians(v) for v in fov_deg_range)
    if sampling == "log_focal":  # focal ~ 1 / tan(fov / 2), log-uniform
        a, b = math.log(math.tan(lo / 2.0)), math.log(math.tan(hi / 2.0))
        return 2.0 * math.atan(math.exp(rng.uniform(a, b)))
    return math.radians(rng.uniform(*fov_deg_range))


def _sample_camera(rng: np.random.Generator, cfg: SyntheticConfig):
    w, h = cfg.image_sizes[int(rng.integers(len(cfg.image_sizes)))]
    if rng.random() < cfg.portrait_prob:
        w, h = h, w
    fov = sample_fov(rng, cfg.fov_deg_range, cfg.fov_sampling)
    fx = (w / 2.0) / math.tan(fov / 2.0)
    fy = fx * rng.uniform(*cfg.aspect_range)
    off = cfg.principal_offset_frac
    cx = (w - 1) / 2.0 + rng.uniform(-off, off) * w
    cy = (h - 1) / 2.0 + rng.uniform(-off, off) * h
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, (int(w), int(h))


class _KeypointLayout:
    """Mixture of rotated anisotropic Gaussian blobs + a uniform part over one image."""

    def __init__(self, rng: np.random.Generator, size: tuple[int, int], cfg: SyntheticConfig):
        w, h = size
        k = int(rng.integers(cfg.n_clusters_range[0], cfg.n_clusters_range[1] + 1))
        self.size = size
        self.centres = rng.uniform((0.0, 0.0), (w - 1.0, h - 1.0), size=(k, 2))
        sig = rng.uniform(*cfg.cluster_sigma_frac, size=(k, 2)) * max(w, h)
        ang = rng.uniform(0.0, math.pi, size=k)
        ca, sa = np.cos(ang), np.sin(ang)
        rot = np.stack([np.stack([ca, -sa], -1), np.stack([sa, ca], -1)], -2)   # (k, 2, 2)
        self.L = rot * sig[:, None, :]                                            # rot @ diag
        u = rng.uniform(*cfg.uniform_kp_frac_range)
        wts = rng.dirichlet(np.full(k, 0.7)) * (1.0 - u)
        self.cum = np.cumsum(np.append(wts, u))
        self.cum[-1] = 1.0

    def sample(self, rng: np.random.Generator, m: int) -> np.ndarray:
        """About ``m`` pixels (fewer after rejecting those outside the image)."""
        w, h = self.size
        comp = np.searchsorted(self.cum, rng.random(m), side="right")
        k = len(self.centres)
        uni = comp >= k
        gi = np.minimum(comp, k - 1)
        z = rng.standard_normal((m, 2))
        L = self.L[gi]
        pts = self.centres[gi] + L[:, :, 0] * z[:, :1] + L[:, :, 1] * z[:, 1:]
        n_uni = int(uni.sum())
        pts[uni] = rng.random((n_uni, 2)) * (w - 1.0, h - 1.0)
        return pts[_inside(pts, self.size)]


# ----------------------------------------------------------------------------- sampling


def _resolve(cfg: SyntheticConfig, rng: np.random.Generator) -> dict[str, Any]:
    scene = cfg.scene
    if scene == "mixed":
        scene = "indoor" if rng.random() < cfg.indoor_prob else "outdoor"
    p = {k: (getattr(cfg, k) if getattr(cfg, k) is not None else v)
         for k, v in _PRESETS[scene].items()}
    p["scene"] = scene
    return p


def _largest_remainder(total: int, weights: np.ndarray) -> np.ndarray:
    raw = total * weights / weights.sum()
    counts = np.floor(raw).astype(np.int64)
    rest = total - int(counts.sum())
    if rest > 0:
        counts[np.argsort(-(raw - counts), kind="stable")[:rest]] += 1
    return counts


def _outlier_counts(rng, cfg: SyntheticConfig, n_out: int) -> np.ndarray:
    w = np.asarray(cfg.outlier_mix, dtype=np.float64)
    if cfg.outlier_mix_concentration is not None and n_out > 0:
        pos = w > 0
        jit = np.zeros(3)
        jit[pos] = rng.dirichlet(cfg.outlier_mix_concentration * w[pos] / w[pos].sum())
        w = jit
    return _largest_remainder(n_out, w)


class _Pool:
    """Growing set of image-1 keypoints with a 3D scene point and their camera-2 projection."""

    def __init__(self):
        self.kp1: list[np.ndarray] = []
        self.X: list[np.ndarray] = []
        self.kp2: list[np.ndarray] = []
        self.vis: list[np.ndarray] = []
        self.n_drawn = 0

    def cat(self):
        return (np.concatenate(self.kp1), np.concatenate(self.X), np.concatenate(self.kp2),
                np.concatenate(self.vis))

    @property
    def n_valid(self) -> int:
        return int(sum(len(a) for a in self.kp1))

    @property
    def n_vis(self) -> int:
        return int(sum(int(a.sum()) for a in self.vis))


def _backproject(rng, pix, K1, planes: _Planes, depth_range, free_frac):
    """Scene point seen at each pixel of camera 1 (nearest plane hit or a free point)."""
    dmin, dmax = depth_range
    rays = np.empty((len(pix), 3))
    rays[:, :2] = normalize(pix, K1)
    rays[:, 2] = 1.0
    z = planes.ray_cast(np.zeros(3), rays)  # ray z-component is 1, so s == depth
    fi = np.flatnonzero(rng.random(len(pix)) < free_frac)
    if len(fi):
        # free point in front of the surface (or in the "sky"), log-uniform depth
        zcap = np.minimum(z[fi] * 0.98, dmax)  # inf (no surface) -> dmax
        fi = fi[zcap > dmin * 1.01]
        zcap = zcap[zcap > dmin * 1.01]
        lo = math.log(dmin)
        z[fi] = np.exp(lo + rng.random(len(fi)) * (np.log(zcap) - lo))
    valid = np.isfinite(z) & (z >= dmin) & (z <= dmax)
    return pix[valid], rays[valid] * z[valid, None]


def _visible2(X, R, traw, K2, size2, planes: _Planes, dmin):
    """Visibility in camera 2 (in front, inside the image, not occluded) and projection."""
    X2 = _lin(X, R, traw)
    front = X2[:, 2] > 1e-2 * dmin
    uv = np.full((len(X), 2), np.nan)
    uv[front] = _project(X2[front], K2)
    vis = front.copy()
    vis[front] = _inside(uv[front], size2)
    idx = np.flatnonzero(vis)
    if len(idx):
        C2 = -R.T @ traw
        s = planes.ray_cast(C2, X[idx] - C2)
        vis[idx[s < 1.0 - 1e-7]] = False
    return uv, vis


def _orbit_motion(rng, X, cfg: SyntheticConfig):
    """Camera 2 = camera 1 turned about an axis through the object's centre (a turntable).

    The axis is the (camera-1) vertical tilted by up to ~20 deg; the aim then jitters by a
    few degrees. Returns ``(R, C2)``: world = camera-1 frame, ``X2 = R (X - C2)``.
    """
    c = np.median(X, axis=0)
    axis = _unit(np.array([0.0, 1.0, 0.0]) + 0.2 * rng.standard_normal(3))
    ang = math.radians(rng.uniform(*cfg.orbit_deg_range)) * rng.choice([-1.0, 1.0])
    Ra = _rotvec_to_R(axis * ang)
    C2 = c - Ra @ c
    R = _rotvec_to_R(_random_unit(rng) * math.radians(rng.uniform(0.0, 3.0))) @ Ra.T
    return R, C2


def _sample_motion(rng, p, X, planes: _Planes, cfg: SyntheticConfig):
    Xs = X[:1024]  # (random) subset is plenty for the scene statistics
    med = float(np.median(Xs[:, 2]))
    if p["scene"] == "object":
        R, C2 = _orbit_motion(rng, Xs, cfg)
        R = _inplane_roll(rng, R, cfg)
        b = float(np.linalg.norm(C2))
        return R, -R @ C2, b, b / med, "orbit"
    kind = _MOTIONS[int(np.searchsorted(np.cumsum(p["motion_mix"]) / sum(p["motion_mix"]),
                                        rng.random(), side="right").clip(0, 2))]
    ratio = float(_loguniform(rng, *p["baseline_ratio_range"]))
    b = ratio * med
    best = (-1.0, None)
    for _ in range(8):  # a direction with room to move (never drive through a wall)
        if kind == "forward":
            d = _unit(np.array([0.0, 0.0, 1.0]) + 0.15 * rng.standard_normal(3))
        elif kind == "sideways":
            d = _unit(np.array([rng.choice([-1.0, 1.0]), 0.25 * rng.standard_normal(),
                                0.15 * rng.standard_normal()]))
        else:
            d = _random_unit(rng)
        room = 0.5 * float(planes.ray_cast(np.zeros(3), d[None, :])[0])
        if room > best[0]:
            best = (room, d)
        if room >= b:
            break
    room, d = best
    b = min(b, room)
    C2 = b * d
    max_rot = math.radians(cfg.max_rotation_deg)
    Rl = np.eye(3)
    if rng.random() < p["fixation_prob"]:
        # re-aim camera 2 at the scene centre: R_look maps the viewing direction v
        # (camera-1 frame) onto the optical axis e_z; only partially when that alone
        # would use up most of the rotation budget
        v = _unit(np.median(Xs, axis=0) - C2)
        ax = np.cross(v, [0.0, 0.0, 1.0])
        sn = float(np.linalg.norm(ax))
        if sn > 1e-12:
            ang = math.atan2(sn, float(v[2]))
            cap = 0.8 * max_rot * rng.uniform(0.75, 1.0)
            Rl = _rotvec_to_R(ax / sn * min(ang, cap))
    for _ in range(8):  # random perturbation, skewed to small angles, within the budget
        R = _rotvec_to_R(_random_unit(rng) * max_rot * rng.random() ** p["rotation_power"]) @ Rl
        if rotation_angle_deg(R) <= cfg.max_rotation_deg:
            break
    else:
        rv = _R_to_rotvec(R)
        R = _rotvec_to_R(rv * (max_rot / np.linalg.norm(rv)))
    R = _inplane_roll(rng, R, cfg)
    traw = -R @ C2
    return R, traw, b, b / med, kind


def _inplane_roll(rng, R: np.ndarray, cfg: SyntheticConfig) -> np.ndarray:
    """``Rz(roll) @ R``: camera 2 rolls about its own optical axis (no draw when disabled)."""
    if cfg.inplane_rotation_deg <= 0:
        return R
    roll = math.radians(rng.uniform(-cfg.inplane_rotation_deg, cfg.inplane_rotation_deg))
    return _rotvec_to_R(np.array([0.0, 0.0, roll])) @ R


def _near_miss(rng, kp2_true, size2, lo, hi):
    """Displace by U(lo, hi) px in a random direction (flip if leaving the image)."""
    m = len(kp2_true)
    mag = rng.uniform(lo, hi, m)
    ang = rng.uniform(0.0, 2.0 * math.pi, m)
    dv = np.stack([np.cos(ang), np.sin(ang)], 1) * mag[:, None]
    out = kp2_true + dv
    bad = ~_inside(out, size2)
    out[bad] = kp2_true[bad] - dv[bad]
    return out, _inside(out, size2)


def _patch_sizes(rng, n_local: int, lo: int, hi: int) -> np.ndarray:
    if n_local <= 0:
        return np.zeros(0, dtype=np.int64)
    if n_local <= lo:
        return np.array([n_local])
    sizes = rng.integers(lo, hi + 1, size=n_local // max(lo, 1) + 2)
    cs = np.cumsum(sizes)
    P = int(np.searchsorted(cs, n_local) + 1)
    sizes = sizes[:P].copy()
    sizes[-1] -= int(cs[P - 1] - n_local)
    if sizes[-1] < lo and P > 1:
        sizes[-2] += sizes[-1]
        sizes = sizes[:-1]
    return sizes


def _apply_H(H: np.ndarray, pts: np.ndarray):
    """Apply per-point homographies H (M, 3, 3) to pts (M, 2); returns (uv, w)."""
    q = np.einsum("mij,mj->mi", H[:, :, :2], pts) + H[:, :, 2]
    return q[:, :2] / q[:, 2:3], q[:, 2]


def _local_patches(rng, n_local, ckp1, ckp2, K1, K2, E, size1, size2, cfg: SyntheticConfig):
    """Spatial clusters in image 1, each mapped to image 2 by ONE wrong homography."""
    sizes = _patch_sizes(rng, n_local, *cfg.patch_size_range)
    P = len(sizes)
    H_all = np.zeros((P, 3, 3))
    out1: list[np.ndarray | None] = [None] * P
    out2: list[np.ndarray | None] = [None] * P
    todo = np.arange(P)
    w2, h2 = size2
    scale = 0.5 * (K2[0, 0] / K1[0, 0] + K2[1, 1] / K1[1, 1])
    for _ in range(8):
        if len(todo) == 0:
            break
        q = len(todo)
        ci = rng.integers(len(ckp1), size=q)
        c1, c2t = ckp1[ci], ckp2[ci]
        mag = rng.uniform(*cfg.patch_shift_px, q)
        ang = rng.uniform(0.0, 2.0 * math.pi, q)
        sh = np.stack([np.cos(ang), np.sin(ang)], 1) * mag[:, None]
        c2 = c2t + sh
        bad = ~_inside(c2, size2)
        c2[bad] = c2t[bad] - sh[bad]
        c2 = np.clip(c2, 0.0, [w2 - 1.0, h2 - 1.0])
        lie = symmetric_epipolar_distance(normalize(c1, K1), normalize(c2, K2), E) \
            >= cfg.patch_min_ys
        th = rng.uniform(-0.25, 0.25, q)
        s = scale * _loguniform(rng, 0.85, 1.18, q)
        shear = rng.uniform(-0.1, 0.1, q)
        A = np.empty((q, 2, 2))
        A[:, 0, 0], A[:, 0, 1] = s * np.cos(th), s * (-np.sin(th) + shear)
        A[:, 1, 0], A[:, 1, 1] = s * np.sin(th), s * np.cos(th)
        pp = rng.normal(0.0, 1e-4, (q, 2))
        # H = T(c2) @ [[A, 0], [pp, 1]] @ T(-c1)
        H = np.zeros((q, 3, 3))
        H[:, :2, :2] = A
        H[:, 2, :2] = pp
        H[:, 2, 2] = 1.0
        T1 = np.tile(np.eye(3), (q, 1, 1))
        T1[:, :2, 2] = -c1
        T2 = np.tile(np.eye(3), (q, 1, 1))
        T2[:, :2, 2] = c2
        H = T2 @ H @ T1
        H /= H[:, 2:3, 2:3]
        sig = rng.uniform(*cfg.patch_sigma_px, q)
        cand = 3 * sizes[todo] + 8
        rep = np.repeat(np.arange(q), cand)
        p1 = c1[rep] + sig[rep, None] * rng.standard_normal((len(rep), 2))
        p2, wq = _apply_H(H[rep], p1)
        ok = _inside(p1, size1) & (wq > 0.1) & _inside(p2, size2)
        # rank valid candidates inside their patch and keep the first sizes[patch]
        starts = np.concatenate([[0], np.cumsum(cand)[:-1]])
        csum = np.cumsum(ok)
        before = np.concatenate([[0], csum])[starts]
        rank = csum - before[rep]
        keep = ok & (rank <= sizes[todo][rep])
        got = np.bincount(rep[keep], minlength=q)
        done = (got >= sizes[todo]) & lie
        for j in np.flatnonzero(done):  # loop over patches (not points)
            pid = todo[j]
            sel = keep & (rep == j)
            out1[pid], out2[pid] = p1[sel], p2[sel]
            H_all[pid] = H[j]
        todo = todo[~done]
    if len(todo):
        return None
    pid = np.repeat(np.arange(P), sizes).astype(np.int32)
    kp1 = np.concatenate(out1) if P else np.zeros((0, 2))
    kp2 = np.concatenate(out2) if P else np.zeros((0, 2))
    return kp1, kp2, pid, H_all


def _add_noise(rng, kp, sigma, size):
    """Gaussian noise; where it would leave the image the noise is mirrored (then clipped)."""
    if sigma <= 0:
        return kp.copy()
    n = rng.normal(0.0, sigma, kp.shape)
    out = kp + n
    bad = ~_inside(out, size)
    out[bad] = kp[bad] - n[bad]
    w, h = size
    return np.clip(out, 0.0, [w - 1.0, h - 1.0])


def _try_pair(rng: np.random.Generator, cfg: SyntheticConfig, n_in: int, counts: np.ndarray):
    n_uni, n_nm, n_loc = (int(c) for c in counts)
    N = cfg.n_points
    p = _resolve(cfg, rng)
    K1, size1 = _sample_camera(rng, cfg)
    if rng.random() < p["same_camera_prob"]:
        K2, size2 = K1.copy(), size1
    else:
        K2, size2 = _sample_camera(rng, cfg)
    n_planes = int(rng.integers(cfg.n_planes_range[0], cfg.n_planes_range[1] + 1))
    if p["scene"] == "object":
        world = _object_scene(rng)
    else:
        world = _outdoor_scene(rng, n_planes) if p["scene"] == "outdoor" else \
            _indoor_scene(rng, n_planes)
    # an object stays centred in view 1 (narrow fields of view would lose it otherwise)
    planes = world if p["scene"] == "object" else world.rotated(_camera_tilt(rng, p["scene"]))
    layout = _KeypointLayout(rng, size1, cfg)
    free_frac = rng.uniform(*cfg.free_point_frac_range)
    if p["scene"] == "object":
        free_frac = 0.0  # empty background: no floating points either
    dr = p["depth_range"]

    need_vis = n_in + math.ceil(1.2 * n_nm) + (4 if n_nm else 0) + (16 if n_loc else 0)
    need_any = n_in + n_nm + n_uni + 8
    pool = _Pool()
    m = max(math.ceil(cfg.oversample * max(need_any, need_vis)), 256)
    motion = None
    for _ in range(6):
        pix = layout.sample(rng, m)
        pool.n_drawn += m
        kp1, X = _backproject(rng, pix, K1, planes, dr, free_frac)
        if motion is None:
            if len(X) < max(16, 0.05 * m):
                return None  # mostly sky / out-of-range: new scene
            motion = _sample_motion(rng, p, X, planes, cfg)
        R, traw = motion[0], motion[1]
        uv, vis = _visible2(X, R, traw, K2, size2, planes, dr[0])
        pool.kp1.append(kp1)
        pool.X.append(X)
        pool.kp2.append(uv)
        pool.vis.append(vis)
        nv, na = pool.n_vis, pool.n_valid
        if nv >= need_vis and na >= need_any:
            break
        rate_v = max(nv, 1) / pool.n_drawn
        rate_a = max(na, 1) / pool.n_drawn
        if rate_v < 0.01:
            return None  # hardly any overlap: new scene / motion
        m = math.ceil(1.3 * max((need_vis - nv) / rate_v, (need_any - na) / rate_a, 64))
        m = min(m, 40 * N + 1000)
    else:
        return None
    R, traw, baseline, ratio, mkind = motion
    kp1_all, X_all, kp2_all, vis_all = pool.cat()
    vis_idx = rng.permutation(np.flatnonzero(vis_all))
    inl = vis_idx[:n_in]
    rest = vis_idx[n_in:]
    nm_sel = np.zeros(0, dtype=np.int64)
    nm_kp2 = np.zeros((0, 2))
    if n_nm:
        disp, ok = _near_miss(rng, kp2_all[rest], size2, *cfg.near_miss_px)
        okidx = np.flatnonzero(ok)[:n_nm]
        if len(okidx) < n_nm:
            return None
        nm_sel, nm_kp2 = rest[okidx], disp[okidx]
    used = np.zeros(len(kp1_all), dtype=bool)
    used[inl] = True
    used[nm_sel] = True
    free_idx = np.flatnonzero(~used)
    if len(free_idx) < n_uni:
        return None
    uni_sel = rng.choice(free_idx, size=n_uni, replace=False) if n_uni else free_idx[:0]
    uni_kp2 = rng.uniform((0.0, 0.0), (size2[0] - 1.0, size2[1] - 1.0), size=(n_uni, 2))
    if n_loc:
        ckp = vis_all
        E = essential_from_motion(R, traw)
        loc = _local_patches(rng, n_loc, kp1_all[ckp], kp2_all[ckp], K1, K2, E, size1, size2,
                             cfg)
        if loc is None:
            return None
        loc_kp1, loc_kp2, loc_pid, patch_H = loc
    else:
        loc_kp1, loc_kp2 = np.zeros((0, 2)), np.zeros((0, 2))
        loc_pid, patch_H = np.zeros(0, dtype=np.int32), np.zeros((0, 3, 3))

    nanX = np.full((n_uni + n_loc, 3), np.nan)
    kp1 = np.concatenate([kp1_all[inl], kp1_all[nm_sel], kp1_all[uni_sel], loc_kp1])
    kp2 = np.concatenate([kp2_all[inl], nm_kp2, uni_kp2, loc_kp2])
    X = np.concatenate([X_all[inl], X_all[nm_sel], nanX])
    kind = np.repeat(np.array([INLIER, NEAR_MISS, UNIFORM, LOCAL_CONSISTENT], dtype=np.int8),
                     [n_in, n_nm, n_uni, n_loc])
    pid = np.concatenate([np.full(n_in + n_nm + n_uni, -1, dtype=np.int32), loc_pid])
    assert len(kp1) == N
    return {
        "kp1": kp1, "kp2": kp2, "X": X, "kind": kind, "pid": pid, "patch_H": patch_H,
        "K1": K1, "K2": K2, "size1": size1, "size2": size2, "R": R, "traw": traw,
        "baseline": baseline, "ratio": ratio, "motion": mkind, "scene": p["scene"],
        "meta": {"n_planes": len(planes.n), "free_point_frac": free_frac,
                 "candidates_drawn": pool.n_drawn},
    }


# ----------------------------------------------------------------------------- public API


def _coerce_config(config) -> SyntheticConfig:
    if config is None:
        return SyntheticConfig()
    if isinstance(config, SyntheticConfig):
        return config
    if isinstance(config, Mapping):
        return SyntheticConfig.from_dict(config)
    raise TypeError(f"config must be a SyntheticConfig or a mapping, got {type(config)!r}")


def generate_pair(rng: np.random.Generator, config: SyntheticConfig | None = None
                  ) -> GeneratedPair:
    """Generate one correspondence set of exactly ``config.n_points`` matches.

    The scene/cameras/motion are resampled (at most ``config.max_retries`` times) until the
    requested number of visible inliers and outliers can be produced; otherwise a
    :class:`SyntheticGenerationError` is raised. Never returns fewer points.
    """
    cfg = _coerce_config(config)
    N = cfg.n_points
    ratio = cfg.inlier_ratio if cfg.inlier_ratio is not None else \
        float(rng.uniform(*cfg.inlier_ratio_range))
    n_in = min(N, math.floor(ratio * N + 0.5))
    counts = _outlier_counts(rng, cfg, N - n_in)
    res = None
    for _ in range(cfg.max_retries):
        res = _try_pair(rng, cfg, n_in, counts)
        if res is not None:
            break
    if res is None:
        raise SyntheticGenerationError(
            f"could not generate {N} correspondences ({n_in} inliers, outlier counts "
            f"{counts.tolist()}) after {cfg.max_retries} scene resamplings; lower n_points, "
            f"raise oversample/max_retries or widen the scene/motion ranges")

    sigma = float(cfg.noise_px) if cfg.noise_px is not None else \
        float(rng.uniform(*cfg.noise_px_range))
    kp1 = _add_noise(rng, res["kp1"], sigma, res["size1"])
    kp2 = _add_noise(rng, res["kp2"], sigma, res["size2"])
    kind, pid, X = res["kind"], res["pid"], res["X"]
    if cfg.shuffle:
        perm = rng.permutation(N)
        kp1, kp2, kind, pid, X = kp1[perm], kp2[perm], kind[perm], pid[perm], X[perm]
    R, traw = res["R"], res["traw"]
    t = traw / np.linalg.norm(traw)
    E = essential_from_motion(R, t)
    x1 = normalize(kp1, res["K1"])
    x2 = normalize(kp2, res["K2"])
    ys = symmetric_epipolar_distance(x1, x2, E)
    is_inlier = kind == INLIER
    return GeneratedPair(
        kp1=kp1, kp2=kp2, K1=res["K1"], K2=res["K2"], size1=res["size1"], size2=res["size2"],
        R=R, t=t, E=E, xs=np.concatenate([x1, x2], axis=1), ys=ys, is_inlier=is_inlier,
        outlier_kind=kind, patch_id=pid, points3d=X, patch_H=res["patch_H"],
        inlier_ratio=float(is_inlier.mean()), noise_px=sigma, baseline=float(res["baseline"]),
        baseline_ratio=float(res["ratio"]), scene=res["scene"], motion=res["motion"],
        meta=res["meta"])


def pair_rng(seed: int, index: int) -> np.random.Generator:
    """The generator used for pair ``index`` of ``generate_pairs(seed, ...)``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))


def generate_pairs(seed: int, count: int, config: SyntheticConfig | None = None,
                   start: int = 0) -> list[GeneratedPair]:
    """Deterministic list of pairs; pair ``i`` depends only on ``(seed, i)``."""
    cfg = _coerce_config(config)
    return [generate_pair(pair_rng(seed, i), cfg) for i in range(start, start + int(count))]


def sample_batch(rng: np.random.Generator, batch_size: int,
                 config: SyntheticConfig | None = None) -> dict[str, np.ndarray]:
    """Stack ``batch_size`` fresh pairs for training.

    Returns float32 ``xs`` (B, N, 4), ``ys`` (B, N), ``R`` (B, 3, 3), ``t`` (B, 3),
    ``E`` (B, 3, 3), ``K1``/``K2`` (B, 3, 3), ``kp1``/``kp2`` (B, N, 2), ``inlier_ratio`` (B,);
    ``is_inlier`` (B, N) bool, ``outlier_kind`` (B, N) int8, ``size1``/``size2`` (B, 2) int32.
    """
    cfg = _coerce_config(config)
    pairs = [generate_pair(rng, cfg) for _ in range(int(batch_size))]

    def st(name, dtype):
        return np.stack([np.asarray(getattr(p, name)) for p in pairs]).astype(dtype)

    out = {name: st(name, np.float32) for name in ("xs", "ys", "R", "t", "E", "K1", "K2",
                                                   "kp1", "kp2")}
    out["inlier_ratio"] = np.array([p.inlier_ratio for p in pairs], dtype=np.float32)
    out["is_inlier"] = st("is_inlier", bool)
    out["outlier_kind"] = st("outlier_kind", np.int8)
    out["size1"] = st("size1", np.int32)
    out["size2"] = st("size2", np.int32)
    return out
