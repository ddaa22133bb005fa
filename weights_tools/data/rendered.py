"""Rendered two-view pairs: textured piecewise-planar scenes, real SIFT, exact ground truth.

Each pair is a small scene of textured rectangles (a street with ground, building facades and
boxes; a room with floor, ceiling, walls and furniture boxes; or one dominant facade),
rendered from two known pinhole cameras. Every rectangle is drawn with one homography warp
per view (``cv2.warpPerspective`` of its texture into the rectangle's bounding box) and
composited with a per-pixel z-buffer computed from the rectangle's plane equation. The two
views differ in camera, lighting (per-view gain / gamma / bias and per-plane shading), blur,
noise and JPEG compression. Then, as in the BCLNet / OANet protocol, SIFT (2000 features,
contrast threshold 1e-5) is detected in both images and EVERY keypoint of image 1 is paired
with its nearest neighbour in image 2 by descriptor distance: no ratio test, no mutual check.
The Lowe ratio and the mutual-nearest-neighbour flag are kept as side information.

Ground truth is exact: ``R``, ``t``, ``K1``, ``K2`` are the rendering cameras, and each match is
labelled by ``ys``, the squared symmetric epipolar distance in normalized coordinates under
``E = [t]x R`` (the convention of :mod:`bclfilter.bench.synthetic`; inlier if ``ys < 1e-4``).
For diagnosis, each keypoint of image 1 is also back-projected onto the surface it sees and
re-projected into view 2 (``kp2_true``, with an occlusion test against view 2's z-buffer).

Conventions (as :mod:`bclfilter.bench.synthetic`)
------------------------------------------------
* World and camera frames: x right, y down, z forward; pixels in OpenCV convention (pixel
  centres at integer coordinates).
* ``X_c = R_c X_w + t_c`` per camera; relative motion ``X2 = R X1 + t_raw``,
  ``R = R2 R1^T``, ``t = t_raw / |t_raw|`` stored unit-norm, ``E = [t]x R``,
  ``x2^T E x1 = 0`` for normalized points.

Determinism: pair ``i`` of :func:`generate_rendered_pairs` depends only on ``(seed, i)``,
the textures shipped in ``bclfilter/assets/textures`` and the OpenCV version (SIFT).

Cost: about 0.2-0.5 s per pair on one CPU core (two renders, two SIFT runs, two brute-force
matchings of 2000 x 2000 descriptors); see ``bclfilter.bench.suites`` for the cached suites.

Public API
----------
``RenderConfig`` (frozen dataclass), ``render_pair(rng, config)`` and
``generate_rendered_pairs(seed, count, config)`` (``bclfilter.bench.synthetic.GeneratedPair``),
``match_features(img1, img2, ...)``,
``load_textures()``, ``texture_dir()``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bclfilter.bench.synthetic import (
    GeneratedPair,
    essential_from_motion,
    normalize,
    pair_rng,
    sample_fov,
    symmetric_epipolar_distance,
)

__all__ = [
    "RenderConfig",
    "RenderGenerationError",
    "generate_rendered_pairs",
    "load_textures",
    "match_features",
    "render_pair",
    "texture_dir",
]

_SCENES = ("street", "room", "facade", "object")
_NEAR = 0.05  # near clipping distance (scene units, metres)
_MAX_CELLS = 48  # texture cells per rectangle at most
_CAMERA2_DRAWS = 8  # camera-2 draws per rendered view 1


class RenderGenerationError(RuntimeError):
    """Raised when no usable pair was found within ``RenderConfig.max_retries`` attempts."""


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class RenderConfig:
    """Configuration of the rendered generator (immutable, hashable).

    Unknown keys (constructor via :meth:`from_dict`, :meth:`replace`) raise ``ValueError``.
    Ranges are ``(lo, hi)`` and sampled uniformly per pair / per view unless noted.
    """

    #: (w, h) of both images in pixels
    image_size: tuple[int, int] = (640, 480)
    #: SIFT: features kept per image, contrast threshold (1e-5 as in the OANet dumps)
    n_features: int = 2000
    contrast_threshold: float = 1e-5
    #: relative weights of the scene types ``("street", "room", "facade")``, optionally a 4th
    #: for ``"object"`` (textured boxes on an empty background, cameras orbiting them)
    scene_mix: tuple[float, ...] = (0.45, 0.35, 0.2)
    #: horizontal field of view of each camera, degrees
    fov_deg_range: tuple[float, float] = (40.0, 85.0)
    #: ``'uniform'`` FOV or ``'log_focal'`` (focal log-uniform: narrow FOV well represented)
    fov_sampling: str = "uniform"
    #: probability that both views share one camera (same K)
    same_camera_prob: float = 0.3
    #: |principal point - image centre| at most this fraction of the image size
    principal_offset_frac: float = 0.03
    #: baseline / fixation depth, log-uniform
    baseline_ratio_range: tuple[float, float] = (0.05, 1.5)
    #: random re-aiming (yaw / pitch) of camera 2 away from the fixation point, and roll, degrees
    aim_jitter_deg: float = 12.0
    roll_deg: float = 12.0
    #: photometric changes per view
    gain_range: tuple[float, float] = (0.6, 1.4)
    gamma_range: tuple[float, float] = (0.7, 1.4)
    bias_range: tuple[float, float] = (-20.0, 20.0)
    plane_shading_jitter: float = 0.2
    blur_prob: float = 0.6
    blur_sigma_range: tuple[float, float] = (0.3, 2.0)
    noise_sigma_range: tuple[float, float] = (0.5, 6.0)
    jpeg_prob: float = 0.5
    jpeg_quality_range: tuple[int, int] = (60, 95)
    #: a pair is accepted when at least this fraction of view 1's pixels is seen by view 2
    min_overlap: float = 0.2
    #: and image 1 has at least this many keypoints
    min_matches: int = 64
    max_retries: int = 20
    #: texture atlas of one rectangle at most this many texels
    max_texture_pixels: int = 1_500_000
    label_threshold: float = 1e-4

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (list, np.ndarray)):
                object.__setattr__(self, f.name, tuple(v))
        self._validate()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RenderConfig:
        """Build from a mapping; unknown keys raise ``ValueError`` naming them."""
        if not isinstance(d, Mapping):
            raise TypeError(f"RenderConfig.from_dict expects a mapping, got {type(d)!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"RenderConfig: unknown key(s) {unknown}; valid keys are "
                             f"{sorted(names)}")
        return cls(**dict(d))

    def replace(self, **changes) -> RenderConfig:
        return self.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def _validate(self):
        def pair(name, lo=None, hi=None):
            v = getattr(self, name)
            if len(v) != 2 or not v[0] <= v[1]:
                raise ValueError(f"RenderConfig.{name} must be (lo, hi) with lo <= hi, got {v}")
            if (lo is not None and v[0] < lo) or (hi is not None and v[1] > hi):
                raise ValueError(f"RenderConfig.{name} must lie in [{lo}, {hi}], got {v}")

        w, h = self.image_size
        if len(self.image_size) != 2 or min(w, h) < 64:
            raise ValueError(f"RenderConfig.image_size must be (w, h) with w, h >= 64, got "
                             f"{self.image_size}")
        if self.n_features < 8:
            raise ValueError(f"RenderConfig.n_features must be >= 8, got {self.n_features}")
        if len(self.scene_mix) not in (3, 4) or min(self.scene_mix) < 0 or \
                sum(self.scene_mix) <= 0:
            raise ValueError(f"RenderConfig.scene_mix must be 3 or 4 non-negative weights for "
                             f"{_SCENES} with a positive sum, got {self.scene_mix}")
        pair("fov_deg_range", 10.0, 150.0)
        if self.fov_sampling not in ("uniform", "log_focal"):
            raise ValueError("RenderConfig.fov_sampling must be 'uniform' or 'log_focal', got "
                             f"{self.fov_sampling!r}")
        pair("baseline_ratio_range", 1e-4)
        if self.baseline_ratio_range[0] <= 0:
            raise ValueError("RenderConfig.baseline_ratio_range must be positive")
        pair("gain_range", 0.0)
        pair("gamma_range", 0.05)
        pair("bias_range")
        pair("blur_sigma_range", 0.0)
        pair("noise_sigma_range", 0.0)
        pair("jpeg_quality_range", 1, 100)
        for name in ("same_camera_prob", "blur_prob", "jpeg_prob", "min_overlap"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"RenderConfig.{name} must be in [0, 1], got "
                                 f"{getattr(self, name)}")
        if not 0.0 <= self.principal_offset_frac < 0.5:
            raise ValueError("RenderConfig.principal_offset_frac must be in [0, 0.5)")
        if self.max_retries < 1 or self.min_matches < 8:
            raise ValueError("RenderConfig.max_retries must be >= 1 and min_matches >= 8")
        if self.max_texture_pixels < 4096:
            raise ValueError("RenderConfig.max_texture_pixels must be >= 4096")


# ----------------------------------------------------------------------------- output


# ----------------------------------------------------------------------------- textures


def texture_dir() -> Path:
    """Directory of the shipped texture photographs (see its PROVENANCE.md)."""
    return Path(__file__).resolve().parents[1] / "assets" / "textures"


@functools.lru_cache(maxsize=1)
def load_textures() -> tuple[np.ndarray, ...]:
    """The shipped textures as uint8 grayscale ``(h, w)`` arrays, sorted by file name.

    Raises:
        FileNotFoundError: if the texture directory holds no readable image.
    """
    paths = sorted(p for p in texture_dir().iterdir()
                   if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    images = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            img.setflags(write=False)
            images.append(img)
    if not images:
        raise FileNotFoundError(f"no texture images found in {texture_dir()}")
    return tuple(images)


# ----------------------------------------------------------------------------- scene


@dataclass
class _Rect:
    """A textured rectangle ``P0 + a U + b V``, ``a, b`` in [0, 1]; texels ``(w, h)``."""

    P0: np.ndarray
    U: np.ndarray
    V: np.ndarray
    albedo: float
    cell: float  # metres per texture cell of the atlas
    palette: tuple[int, ...] = ()
    pyramid: list[np.ndarray] = field(default_factory=list)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.U, self.V)
        return n / np.linalg.norm(n)

    def corners(self) -> np.ndarray:
        return np.stack([self.P0, self.P0 + self.U, self.P0 + self.U + self.V, self.P0 + self.V])


@dataclass
class _Scene:
    kind: str
    rects: list[_Rect]
    free_lo: np.ndarray  # AABB of the free space cameras may occupy
    free_hi: np.ndarray
    boxes: list[tuple[np.ndarray, np.ndarray]]  # AABBs cameras must avoid
    sky: bool
    #: ``"object"`` scenes: the object's centre and radius (camera 1 is aimed at it)
    target: np.ndarray | None = None
    radius: float = 0.0


def _box_faces(rng, lo, hi, cell, palette) -> list[_Rect]:
    """The four sides and the top of an axis-aligned box (y down: top is ``y = lo[1]``)."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    alb = rng.uniform(0.6, 1.1)
    faces = [
        (np.array([x0, y0, z0]), np.array([x1 - x0, 0, 0]), np.array([0, y1 - y0, 0])),  # front
        (np.array([x1, y0, z1]), np.array([x0 - x1, 0, 0]), np.array([0, y1 - y0, 0])),  # back
        (np.array([x0, y0, z1]), np.array([0, 0, z0 - z1]), np.array([0, y1 - y0, 0])),  # left
        (np.array([x1, y0, z0]), np.array([0, 0, z1 - z0]), np.array([0, y1 - y0, 0])),  # right
        (np.array([x0, y0, z1]), np.array([x1 - x0, 0, 0]), np.array([0, 0, z0 - z1])),  # top
    ]
    return [_Rect(P0.astype(float), U.astype(float), V.astype(float),
                  alb * rng.uniform(0.85, 1.1), cell, palette) for P0, U, V in faces]


def _palette(rng, n_tex: int, k: int) -> tuple[int, ...]:
    return tuple(int(i) for i in rng.choice(n_tex, size=min(k, n_tex), replace=False))


def _street_scene(rng, n_tex) -> _Scene:
    hc = rng.uniform(1.3, 2.2)  # camera height: the ground is y = hc
    wl, wr = rng.uniform(3.0, 10.0, 2)
    length = rng.uniform(35.0, 90.0)
    zb = rng.uniform(20.0, length)
    rects: list[_Rect] = []
    # ground in segments of growing length (texel density follows the distance)
    edges = [-6.0, 2.0, 6.0, 12.0, 22.0, 40.0, zb + 1.0]
    edges = [e for e in edges if e < zb] + [zb + 1.0]
    ground_pal = _palette(rng, n_tex, int(rng.integers(1, 4)))
    ground_cell = rng.uniform(1.0, 3.0)
    alb = rng.uniform(0.6, 1.0)
    for za, zc in zip(edges[:-1], edges[1:]):
        rects.append(_Rect(np.array([-wl, hc, za]), np.array([wl + wr, 0.0, 0.0]),
                           np.array([0.0, 0.0, zc - za + 0.05]), alb, ground_cell, ground_pal))
    # facades on both sides, as buildings of different setbacks and heights
    for side, w0 in ((-1.0, wl), (1.0, wr)):
        z = -6.0
        prev_x = None
        while z < zb:
            seg = rng.uniform(6.0, 18.0)
            z1 = min(z + seg, zb)
            x = side * (w0 + rng.uniform(0.0, 1.5))
            height = rng.uniform(6.0, 25.0)
            pal = _palette(rng, n_tex, int(rng.integers(1, 3)))
            cell = rng.uniform(2.0, 6.0)
            top = hc - height
            if side < 0:
                P0, U = np.array([x, top, z1]), np.array([0.0, 0.0, -(z1 - z)])
            else:
                P0, U = np.array([x, top, z]), np.array([0.0, 0.0, z1 - z])
            rects.append(_Rect(P0, U, np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1),
                               cell, pal))
            if prev_x is not None and abs(prev_x - x) > 1e-6:  # the step between setbacks
                xa, xb = sorted((prev_x, x))
                rects.append(_Rect(np.array([xa, top, z]), np.array([xb - xa, 0.0, 0.0]),
                                   np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1), cell,
                                   pal))
            prev_x = x
            z = z1
    # back facade closing the street
    hb = rng.uniform(8.0, 30.0)
    rects.append(_Rect(np.array([-wl - 2.0, hc - hb, zb]), np.array([wl + wr + 4.0, 0.0, 0.0]),
                       np.array([0.0, hb, 0.0]), rng.uniform(0.6, 1.1), rng.uniform(2.0, 6.0),
                       _palette(rng, n_tex, 2)))
    boxes = []
    for _ in range(int(rng.integers(0, 6))):
        bw, bh, bd = rng.uniform(1.0, 3.0), rng.uniform(1.0, 2.5), rng.uniform(1.0, 4.5)
        x = rng.uniform(-wl + 0.5, wr - 0.5 - bw)
        z = rng.uniform(4.0, min(30.0, zb - bd - 1.0))
        lo, hi = np.array([x, hc - bh, z]), np.array([x + bw, hc, z + bd])
        boxes.append((lo, hi))
        rects += _box_faces(rng, lo, hi, rng.uniform(1.0, 3.0), _palette(rng, n_tex, 2))
    free_lo = np.array([-wl + 0.8, hc - 3.0, -4.0])
    free_hi = np.array([wr - 0.8, hc - 1.0, zb - 3.0])
    return _Scene("street", rects, free_lo, free_hi, boxes, sky=True)


def _room_scene(rng, n_tex) -> _Scene:
    hc = rng.uniform(1.0, 1.7)
    height = rng.uniform(2.4, 3.4)
    wl, wr = rng.uniform(1.5, 4.5, 2)
    zb, zf = rng.uniform(3.5, 10.0), rng.uniform(1.0, 3.0)
    yt = hc - height
    rects = [
        # floor, ceiling
        _Rect(np.array([-wl, hc, -zf]), np.array([wl + wr, 0.0, 0.0]),
              np.array([0.0, 0.0, zb + zf]), rng.uniform(0.6, 1.0), rng.uniform(0.6, 2.0),
              _palette(rng, n_tex, 2)),
        _Rect(np.array([-wl, yt, zb]), np.array([wl + wr, 0.0, 0.0]),
              np.array([0.0, 0.0, -(zb + zf)]), rng.uniform(0.7, 1.1), rng.uniform(0.6, 2.0),
              _palette(rng, n_tex, 1)),
        # left, right, back, front walls
        _Rect(np.array([-wl, yt, zb]), np.array([0.0, 0.0, -(zb + zf)]),
              np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1), rng.uniform(0.8, 2.5),
              _palette(rng, n_tex, 2)),
        _Rect(np.array([wr, yt, -zf]), np.array([0.0, 0.0, zb + zf]),
              np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1), rng.uniform(0.8, 2.5),
              _palette(rng, n_tex, 2)),
        _Rect(np.array([-wl, yt, zb]), np.array([wl + wr, 0.0, 0.0]),
              np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1), rng.uniform(0.8, 2.5),
              _palette(rng, n_tex, 2)),
        _Rect(np.array([wr, yt, -zf]), np.array([-(wl + wr), 0.0, 0.0]),
              np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1), rng.uniform(0.8, 2.5),
              _palette(rng, n_tex, 2)),
    ]
    boxes = []
    for _ in range(int(rng.integers(0, 7))):
        bw, bh, bd = rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.4), rng.uniform(0.3, 1.5)
        x = rng.uniform(-wl, wr - bw)
        z = rng.uniform(0.8, zb - bd)
        lo, hi = np.array([x, hc - bh, z]), np.array([x + bw, hc, z + bd])
        boxes.append((lo, hi))
        rects += _box_faces(rng, lo, hi, rng.uniform(0.3, 1.0), _palette(rng, n_tex, 2))
    free_lo = np.array([-wl + 0.3, yt + 0.4, -zf + 0.3])
    free_hi = np.array([wr - 0.3, hc - 0.6, zb - 0.5])
    return _Scene("room", rects, free_lo, free_hi, boxes, sky=False)


def _facade_scene(rng, n_tex) -> _Scene:
    hc = rng.uniform(1.3, 2.2)
    dist = rng.uniform(8.0, 30.0)
    yaw = math.radians(rng.uniform(-40.0, 40.0))
    width, height = rng.uniform(25.0, 70.0), rng.uniform(10.0, 35.0)
    u = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
    centre = np.array([rng.uniform(-3.0, 3.0), 0.0, dist])
    P0 = centre - u * width / 2.0
    P0[1] = hc - height
    rects = [
        _Rect(P0, u * width, np.array([0.0, height, 0.0]), rng.uniform(0.6, 1.1),
              rng.uniform(2.0, 8.0), _palette(rng, n_tex, int(rng.integers(1, 4)))),
        _Rect(np.array([-40.0, hc, -6.0]), np.array([80.0, 0.0, 0.0]),
              np.array([0.0, 0.0, dist + 30.0]), rng.uniform(0.6, 1.0), rng.uniform(1.0, 3.0),
              _palette(rng, n_tex, 2)),
    ]
    boxes = []
    for _ in range(int(rng.integers(0, 4))):
        bw, bh, bd = rng.uniform(1.0, 3.0), rng.uniform(1.0, 2.5), rng.uniform(1.0, 3.0)
        x, z = rng.uniform(-8.0, 8.0), rng.uniform(4.0, max(4.5, dist * 0.7))
        lo, hi = np.array([x, hc - bh, z]), np.array([x + bw, hc, z + bd])
        boxes.append((lo, hi))
        rects += _box_faces(rng, lo, hi, rng.uniform(1.0, 3.0), _palette(rng, n_tex, 2))
    free_lo = np.array([-10.0, hc - 3.0, -5.0])
    free_hi = np.array([10.0, hc - 1.0, dist * 0.6])
    return _Scene("facade", rects, free_lo, free_hi, boxes, sky=True)


def _object_scene(rng, n_tex) -> _Scene:
    """One to three textured boxes (a box, maybe a second beside it and one on top) and
    nothing else: the background stays empty (dark, then noise and bias)."""
    rects: list[_Rect] = []
    boxes = []
    sx, sy, sz = rng.uniform(0.25, 1.0, 3)
    lo, hi = np.array([-sx / 2, -sy, -sz / 2]), np.array([sx / 2, 0.0, sz / 2])
    parts = [(lo, hi)]
    if rng.random() < 0.5:  # a second box beside the first
        bx, by, bz = rng.uniform(0.15, 0.6, 3)
        x0 = hi[0] + rng.uniform(-0.05, 0.1)
        parts.append((np.array([x0, -by, -bz / 2]), np.array([x0 + bx, 0.0, bz / 2])))
    if rng.random() < 0.5:  # and one on top
        tx, ty, tz = rng.uniform(0.1, 0.9, 3) * np.array([sx, 0.6, sz])
        parts.append((np.array([-tx / 2, -sy - ty, -tz / 2]), np.array([tx / 2, -sy, tz / 2])))
    for blo, bhi in parts:
        boxes.append((blo, bhi))
        rects += _box_faces(rng, blo, bhi, rng.uniform(0.1, 0.5),
                            _palette(rng, n_tex, int(rng.integers(1, 4))))
    all_lo = np.min([b[0] for b in boxes], axis=0)
    all_hi = np.max([b[1] for b in boxes], axis=0)
    centre = 0.5 * (all_lo + all_hi)
    radius = 0.5 * float(np.linalg.norm(all_hi - all_lo))
    big = np.full(3, 1e3)  # cameras may go anywhere outside the boxes
    return _Scene("object", rects, -big, big, boxes, sky=False, target=centre, radius=radius)


_SCENE_BUILDERS = {"street": _street_scene, "room": _room_scene, "facade": _facade_scene,
                   "object": _object_scene}


# ----------------------------------------------------------------------------- texturing


def _texture_atlas(rng, rect: _Rect, textures, texel: float, max_pixels: int) -> np.ndarray:
    """A mosaic of random crops of the palette's textures covering ``rect`` at ``texel`` m."""
    wm, hm = float(np.linalg.norm(rect.U)), float(np.linalg.norm(rect.V))
    texel = max(texel, math.sqrt(wm * hm / max_pixels))
    w, h = max(8, int(math.ceil(wm / texel))), max(8, int(math.ceil(hm / texel)))
    cell = max(rect.cell, math.sqrt(wm * hm / _MAX_CELLS))
    nx, ny = max(1, round(wm / cell)), max(1, round(hm / cell))
    xe = np.linspace(0, w, nx + 1).round().astype(int)
    ye = np.linspace(0, h, ny + 1).round().astype(int)
    atlas = np.empty((h, w), np.uint8)
    for j in range(ny):
        for i in range(nx):
            cw, ch = xe[i + 1] - xe[i], ye[j + 1] - ye[j]
            tex = textures[rect.palette[int(rng.integers(len(rect.palette)))]]
            if rng.random() < 0.5:
                tex = tex.T  # transposes keep the cells from looking alike
            th, tw = tex.shape
            # crop with the cell's aspect, 40-100 % of the texture
            s = rng.uniform(0.4, 1.0)
            cw_t = min(tw, max(4, int(s * min(tw, th * cw / max(ch, 1)))))
            ch_t = min(th, max(4, int(cw_t * ch / max(cw, 1))))
            x0 = int(rng.integers(0, tw - cw_t + 1))
            y0 = int(rng.integers(0, th - ch_t + 1))
            crop = tex[y0:y0 + ch_t, x0:x0 + cw_t]
            flip = int(rng.integers(-1, 3))  # -1, 0, 1 flips, 2 none
            if flip < 2:
                crop = cv2.flip(crop, flip)
            interp = cv2.INTER_AREA if cw < cw_t else cv2.INTER_LINEAR
            atlas[ye[j]:ye[j + 1], xe[i]:xe[i + 1]] = cv2.resize(crop, (cw, ch),
                                                                 interpolation=interp)
    return atlas


def _prepare_textures(rng, scene: _Scene, textures, C1: np.ndarray, f: float, max_pixels: int):
    """Give each rectangle a texture pyramid whose level 0 is sharp near camera 1."""
    for rect in scene.rects:
        # closest point of the rectangle to the first camera -> a texel of ~1 px there
        n = rect.normal
        rel = C1 - rect.P0
        a = np.clip(rel @ rect.U / (rect.U @ rect.U), 0.0, 1.0)
        b = np.clip(rel @ rect.V / (rect.V @ rect.V), 0.0, 1.0)
        closest = rect.P0 + a * rect.U + b * rect.V
        dist = max(float(np.linalg.norm(C1 - closest)), 0.3, abs(float(rel @ n)))
        texel = dist / f * rng.uniform(0.6, 1.2)
        atlas = _texture_atlas(rng, rect, textures, texel, max_pixels)
        pyramid = [atlas]
        while len(pyramid) < 5 and min(pyramid[-1].shape) >= 16:
            pyramid.append(cv2.pyrDown(pyramid[-1]))
        rect.pyramid = pyramid


# ----------------------------------------------------------------------------- rendering


def _look_at(C: np.ndarray, target: np.ndarray, roll: float) -> tuple[np.ndarray, np.ndarray]:
    """World->camera ``(R_c, t_c)`` of a camera at ``C`` looking at ``target``."""
    z = target - C
    z = z / np.linalg.norm(z)
    up = np.array([0.0, -1.0, 0.0])
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    Rc = np.stack([x, y, z])
    c, s = math.cos(roll), math.sin(roll)
    Rc = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ Rc
    return Rc, -Rc @ C


def _sample_K(rng, cfg: RenderConfig) -> np.ndarray:
    w, h = cfg.image_size
    fov = sample_fov(rng, cfg.fov_deg_range, cfg.fov_sampling)
    f = (w / 2.0) / math.tan(fov / 2.0)
    off = cfg.principal_offset_frac
    cx = (w - 1) / 2.0 + rng.uniform(-off, off) * w
    cy = (h - 1) / 2.0 + rng.uniform(-off, off) * h
    return np.array([[f, 0.0, cx], [0.0, f * rng.uniform(0.99, 1.01), cy], [0.0, 0.0, 1.0]])


def _clip_polygon_z(P: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon ``(V, 3)`` to ``z >= near``."""
    out = []
    n = len(P)
    for i in range(n):
        a, b = P[i], P[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def _render_view(scene: _Scene, K: np.ndarray, Rc: np.ndarray, tc: np.ndarray,
                 size: tuple[int, int], shading: np.ndarray, sky: np.ndarray | None):
    """Float32 image, z-buffer (inf where empty) and rectangle id (-1 where empty)."""
    w, h = size
    img = np.zeros((h, w), np.float32) if sky is None else sky.copy()
    zbuf = np.full((h, w), np.inf, np.float32)
    pid = np.full((h, w), -1, np.int32)
    Kinv = np.linalg.inv(K)
    f = 0.5 * (K[0, 0] + K[1, 1])
    for i, rect in enumerate(scene.rects):
        corners = rect.corners() @ Rc.T + tc
        poly = _clip_polygon_z(corners, _NEAR)
        if len(poly) < 3:
            continue
        uv = (poly @ K.T)
        uv = uv[:, :2] / uv[:, 2:3]
        x0 = max(int(math.floor(uv[:, 0].min())), 0)
        x1 = min(int(math.ceil(uv[:, 0].max())) + 1, w)
        y0 = max(int(math.floor(uv[:, 1].min())), 0)
        y1 = min(int(math.ceil(uv[:, 1].max())) + 1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        # plane n.X = d in camera coordinates; along the ray K^-1 [u v 1], z = d / (n K^-1 uv1)
        n = Rc @ rect.normal
        d = float(n @ corners[0])
        abc = n @ Kinv
        xs = np.arange(x0, x1, dtype=np.float32)
        ys = np.arange(y0, y1, dtype=np.float32)[:, None]
        den = abc[0] * xs + (abc[1] * ys + abc[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (d / den).astype(np.float32)
        # texture coordinates of every pixel through the inverse homography
        h0, w0 = rect.pyramid[0].shape
        Hc = np.column_stack([Rc @ rect.U / w0, Rc @ rect.V / h0, corners[0]])  # texel -> cam
        H = K @ Hc
        Hinv = np.linalg.inv(H)
        sw = Hinv[2, 0] * xs + (Hinv[2, 1] * ys + Hinv[2, 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (Hinv[0, 0] * xs + (Hinv[0, 1] * ys + Hinv[0, 2])) / sw
            r = (Hinv[1, 0] * xs + (Hinv[1, 1] * ys + Hinv[1, 2])) / sw
            valid = (z > _NEAR) & (s >= -0.5) & (s < w0 - 0.5) & (r >= -0.5) & (r < h0 - 0.5)
        zb = zbuf[y0:y1, x0:x1]
        valid &= z < zb
        if not valid.any():
            continue
        # mip level from the median texels per pixel of the visible part
        texel_m = float(np.linalg.norm(rect.U)) / w0
        tpp = float(np.median(z[valid])) / f / texel_m
        level = int(np.clip(math.floor(math.log2(max(tpp, 1e-6))), 0, len(rect.pyramid) - 1))
        S = np.diag([2.0 ** level, 2.0 ** level, 1.0])
        T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(rect.pyramid[level], T @ H @ S, (x1 - x0, y1 - y0),
                                     flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        region = img[y0:y1, x0:x1]
        region[valid] = warped[valid].astype(np.float32) * shading[i]
        zb[valid] = z[valid]
        pid[y0:y1, x0:x1][valid] = i
    return img, zbuf, pid


def _sky(rng, size) -> np.ndarray:
    """A smooth gradient with low-frequency clouds, float32 ``(h, w)``."""
    w, h = size
    top, bottom = rng.uniform(150.0, 230.0), rng.uniform(120.0, 220.0)
    grad = np.linspace(top, bottom, h, dtype=np.float32)[:, None] * np.ones((1, w), np.float32)
    clouds = cv2.resize(rng.normal(0.0, 12.0, (6, 8)).astype(np.float32), (w, h),
                        interpolation=cv2.INTER_CUBIC)
    return grad + clouds


def _photometric(rng, img: np.ndarray, cfg: RenderConfig) -> tuple[np.ndarray, dict]:
    """Gain / gamma / bias, blur, noise, JPEG: float32 radiance -> uint8 image."""
    gain = rng.uniform(*cfg.gain_range)
    gamma = rng.uniform(*cfg.gamma_range)
    bias = rng.uniform(*cfg.bias_range)
    x = np.clip(img / 255.0, 0.0, 1.0) ** gamma * (255.0 * gain) + bias
    blur = rng.uniform(*cfg.blur_sigma_range) if rng.random() < cfg.blur_prob else 0.0
    if blur > 0:
        x = cv2.GaussianBlur(x, (0, 0), blur)
    noise = rng.uniform(*cfg.noise_sigma_range)
    x = x + rng.normal(0.0, noise, x.shape).astype(np.float32)
    out = np.clip(x + 0.5, 0, 255).astype(np.uint8)
    quality = None
    if rng.random() < cfg.jpeg_prob:
        quality = int(rng.integers(cfg.jpeg_quality_range[0], cfg.jpeg_quality_range[1] + 1))
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out, {"gain": gain, "gamma": gamma, "bias": bias, "blur": blur, "noise": noise,
                 "jpeg_quality": quality}


# ----------------------------------------------------------------------------- features


def match_features(img1: np.ndarray, img2: np.ndarray, n_features: int = 2000,
                   contrast_threshold: float = 1e-5) -> dict[str, np.ndarray]:
    """SIFT in both images and nearest-neighbour matching of every keypoint of image 1.

    No ratio test and no mutual check are applied (as in the OANet / BCLNet data); both are
    returned as side information. Keypoints are kept in decreasing response order (ties by
    position), at most ``n_features`` per image.

    Args:
        img1, img2: ``(h, w)`` uint8 grayscale images.
        n_features: keypoints kept per image.
        contrast_threshold: SIFT contrast threshold.

    Returns:
        ``kp1 (N, 2)``, ``kp2 (N, 2)`` float64 pixel coordinates of the N matches (N = number
        of keypoints in image 1), ``ratios (N,)`` 1st / 2nd nearest descriptor distance in
        [0, 1] (1 when image 2 has one keypoint), ``mutuals (N,)`` bool, ``n_kp2`` ().
    """
    for name, img in (("img1", img1), ("img2", img2)):
        if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint8:
            shape = getattr(img, "shape", None)
            dtype = getattr(img, "dtype", None)
            raise ValueError(f"{name} must be a (h, w) uint8 grayscale image, got shape "
                             f"{shape} dtype {dtype}")
    sift = cv2.SIFT_create(nfeatures=int(n_features), contrastThreshold=float(contrast_threshold))

    def detect(img):
        kps, desc = sift.detectAndCompute(img, None)
        if desc is None or len(kps) == 0:
            return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
        pts = np.array([k.pt for k in kps], dtype=np.float64)
        resp = np.array([k.response for k in kps])
        order = np.lexsort((pts[:, 0], pts[:, 1], -resp))[:n_features]
        return pts[order], np.ascontiguousarray(desc[order])

    p1, d1 = detect(img1)
    p2, d2 = detect(img2)
    n1, n2 = len(p1), len(p2)
    if n1 == 0 or n2 == 0:
        z = np.zeros((0, 2))
        return {"kp1": z, "kp2": z.copy(), "ratios": np.zeros(0), "mutuals": np.zeros(0, bool),
                "n_kp2": np.int64(n2)}
    # OpenCV's SIFT descriptors hold small integers (0..255) stored as float32, so every
    # partial sum of the GEMM below is an integer < 2^24: the squared distances are exact,
    # independent of the BLAS summation order, and ties break by index (first minimum).
    sq1 = np.einsum("ij,ij->i", d1, d1)
    sq2 = np.einsum("ij,ij->i", d2, d2)
    D = (sq1[:, None] + sq2[None, :]) - 2.0 * (d1 @ d2.T)  # (n1, n2) squared distances
    np.maximum(D, 0.0, out=D)
    nn12 = np.argmin(D, axis=1)
    nn21 = np.argmin(D, axis=0)
    d_1st = np.sqrt(D[np.arange(n1), nn12].astype(np.float64))
    if n2 >= 2:
        d_2nd = np.sqrt(np.partition(D, 1, axis=1)[:, 1].astype(np.float64))
        ratios = np.where(d_2nd > 0, d_1st / np.maximum(d_2nd, 1e-12), 1.0)
    else:
        ratios = np.ones(n1)
    mutuals = nn21[nn12] == np.arange(n1)
    return {"kp1": p1, "kp2": p2[nn12], "ratios": np.clip(ratios, 0.0, 1.0),
            "mutuals": mutuals, "n_kp2": np.int64(n2)}


# ----------------------------------------------------------------------------- one pair


def _inside_any_box(C, boxes, margin=0.3) -> bool:
    return any(np.all(C > lo - margin) and np.all(C < hi + margin) for lo, hi in boxes)


def _surface_points(kp: np.ndarray, K, Rc, tc, pid, scene: _Scene) -> np.ndarray:
    """World points seen at sub-pixel ``kp`` (the rectangle at the rounded pixel), NaN if none."""
    h, w = pid.shape
    ij = np.clip(np.rint(kp).astype(int), 0, [w - 1, h - 1])
    ids = pid[ij[:, 1], ij[:, 0]]
    X = np.full((len(kp), 3), np.nan)
    rays = np.column_stack([normalize(kp, K), np.ones(len(kp))])  # camera frame, z = 1
    C = -Rc.T @ tc
    for i in np.unique(ids[ids >= 0]):
        sel = ids == i
        rect = scene.rects[i]
        n_c = Rc @ rect.normal
        d = float(n_c @ (Rc @ rect.P0 + tc))
        z = d / (rays[sel] @ n_c)
        X[sel] = (rays[sel] * z[:, None]) @ Rc + C[None, :]  # camera -> world: R^T (Xc - t)
    return X


def _sample_camera2(rng, cfg: RenderConfig, scene: _Scene, C1, target, zfix, Xw_grid,
                    n_grid: int, K2):
    """``(R2, t2, baseline_ratio, overlap)`` of one camera-2 draw, or why it was rejected.

    ``overlap`` is the fraction of view 1's grid pixels whose surface point projects inside
    view 2 (in front of it)."""
    w, h = cfg.image_size
    lo, hi = scene.free_lo, scene.free_hi
    ratio = math.exp(rng.uniform(*np.log(cfg.baseline_ratio_range)))
    direction = rng.normal(size=3) * np.array([1.0, 0.3, 1.0])
    direction /= np.linalg.norm(direction)
    C2 = C1 + direction * ratio * zfix
    jd = math.radians(cfg.aim_jitter_deg)
    roll = math.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg))
    jitter = cv2.Rodrigues(np.array([rng.uniform(-jd, jd), rng.uniform(-jd, jd), 0.0]))[0]
    if np.any(C2 < lo - 0.5) or np.any(C2 > hi + 0.5) or _inside_any_box(C2, scene.boxes):
        return "camera 2 outside the free space"
    R2, t2 = _look_at(C2, target, roll)
    R2, t2 = jitter @ R2, jitter @ t2
    Xc2 = Xw_grid @ R2.T + t2
    p2 = Xc2 @ K2.T
    with np.errstate(divide="ignore", invalid="ignore"):
        p2 = p2[:, :2] / p2[:, 2:3]
    inside = (Xc2[:, 2] > _NEAR) & (p2[:, 0] >= 0) & (p2[:, 0] <= w - 1) & (p2[:, 1] >= 0) & (
        p2[:, 1] <= h - 1)
    overlap = float(inside.sum()) / max(n_grid, 1)
    if overlap < cfg.min_overlap:
        return f"overlap {overlap:.2f} < {cfg.min_overlap}"
    return R2, t2, ratio, overlap


def _visible_in_view(Xw: np.ndarray, K, Rc, tc, zbuf: np.ndarray, return_projection=False):
    """``(M,)`` bool: world points (NaN allowed) inside the view, in front, not occluded."""
    h, w = zbuf.shape
    Xc = Xw @ Rc.T + tc
    with np.errstate(invalid="ignore", divide="ignore"):
        q = Xc @ K.T
        uv = q[:, :2] / q[:, 2:3]
        vis = np.isfinite(uv).all(1) & (Xc[:, 2] > _NEAR)
        vis &= (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    ij = np.clip(np.rint(np.nan_to_num(uv)).astype(int), 0, [w - 1, h - 1])
    zseen = zbuf[ij[:, 1], ij[:, 0]]
    with np.errstate(invalid="ignore"):
        vis &= Xc[:, 2] <= zseen * 1.02 + 1e-3
    return (vis, uv) if return_projection else vis


def _try_pair(rng, cfg: RenderConfig, textures, return_images: bool):
    w, h = cfg.image_size
    kinds = list(_SCENES)
    weights = np.asarray(cfg.scene_mix, dtype=np.float64)
    kind = kinds[int(rng.choice(len(weights), p=weights / weights.sum()))]
    scene = _SCENE_BUILDERS[kind](rng, len(textures))
    K1 = _sample_K(rng, cfg)
    K2 = K1.copy() if rng.random() < cfg.same_camera_prob else _sample_K(rng, cfg)
    # camera 1 somewhere in the free space, looking roughly down the scene
    lo, hi = scene.free_lo, scene.free_hi
    C1 = None
    if scene.target is not None:  # an object: aim at it from a distance that frames it
        half_fov = math.atan((w / 2.0) / K1[0, 0])
        dist = scene.radius / math.tan(half_fov * rng.uniform(0.35, 0.8))
        az, el = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-5.0, 40.0))
        C1 = scene.target + dist * np.array([math.sin(az) * math.cos(el), -math.sin(el),
                                             -math.cos(az) * math.cos(el)])
    for _ in range(0 if C1 is not None else 20):
        cand = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]),
                         rng.uniform(lo[2], min(hi[2], lo[2] + 0.4 * (hi[2] - lo[2])))])
        if not _inside_any_box(cand, scene.boxes):
            C1 = cand
            break
    if C1 is None:
        return None, "camera 1 inside a box"
    if scene.target is not None:
        look = scene.target - C1
    else:
        yaw = math.radians(rng.uniform(-40.0, 40.0))
        pitch = math.radians(rng.uniform(-15.0, 8.0))
        look = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch),
                         math.cos(yaw) * math.cos(pitch)])
    R1, t1 = _look_at(C1, C1 + look, math.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg)))
    _prepare_textures(rng, scene, textures, C1, K1[0, 0], cfg.max_texture_pixels)
    albedo = np.array([r.albedo for r in scene.rects])
    jit = cfg.plane_shading_jitter
    sky1 = _sky(rng, cfg.image_size) if scene.sky else None
    img1, zbuf1, pid1 = _render_view(scene, K1, R1, t1, cfg.image_size,
                                     albedo * rng.uniform(1 - jit, 1 + jit, len(albedo)), sky1)
    # fixation point: the median depth seen in the central third of view 1
    centre = zbuf1[h // 3:2 * h // 3, w // 3:2 * w // 3]
    finite = centre[np.isfinite(centre)]
    if finite.size < 0.2 * centre.size:
        return None, "view 1 sees too little surface"
    zfix = float(np.median(finite))
    ray = np.linalg.solve(K1, [(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
    target = C1 + R1.T @ (ray * zfix)
    # camera 2: a baseline in a random, mostly horizontal direction, re-aimed at the target;
    # several draws per scene, since view 1 is already rendered
    grid = np.stack(np.meshgrid(np.arange(4, w, 16), np.arange(4, h, 16)), -1).reshape(-1, 2)
    zg = zbuf1[grid[:, 1], grid[:, 0]]
    seen = np.isfinite(zg)
    Xc1 = np.column_stack([normalize(grid[seen].astype(float), K1), np.ones(seen.sum())])
    Xw_grid = (Xc1 * zg[seen, None]) @ R1 + C1
    why = "no camera 2 draw"
    # overlap = fraction of view 1's grid seen by view 2; of its surface pixels for an object
    # on an empty background (all of the grid elsewhere, as in rendered-v1)
    n_ref = max(int(seen.sum()), 1) if scene.kind == "object" else len(grid)
    shading2 = albedo * rng.uniform(1 - jit, 1 + jit, len(albedo))
    sky2 = _sky(rng, cfg.image_size) if scene.sky else None
    for _ in range(_CAMERA2_DRAWS):
        cam2 = _sample_camera2(rng, cfg, scene, C1, target, zfix, Xw_grid, n_ref, K2)
        if isinstance(cam2, str):
            why = cam2
            continue
        R2, t2, ratio, _ = cam2
        img2, zbuf2, _ = _render_view(scene, K2, R2, t2, cfg.image_size, shading2, sky2)
        # the overlap again, now with occlusions in view 2
        overlap = float(_visible_in_view(Xw_grid, K2, R2, t2, zbuf2).sum()) / n_ref
        if overlap >= cfg.min_overlap:
            break
        why = f"visible overlap {overlap:.2f} < {cfg.min_overlap}"
    else:
        return None, why
    out1, photo1 = _photometric(rng, img1, cfg)
    out2, photo2 = _photometric(rng, img2, cfg)

    m = match_features(out1, out2, cfg.n_features, cfg.contrast_threshold)
    kp1, kp2 = m["kp1"], m["kp2"]
    if len(kp1) < cfg.min_matches:
        return None, f"{len(kp1)} keypoints in image 1 < {cfg.min_matches}"
    # ground truth
    R = R2 @ R1.T
    t_raw = t2 - R @ t1
    baseline = float(np.linalg.norm(t_raw))
    t = t_raw / baseline
    E = essential_from_motion(R, t)
    x1, x2 = normalize(kp1, K1), normalize(kp2, K2)
    ys = symmetric_epipolar_distance(x1, x2, E)
    # diagnosis: where the surface point seen at kp1 lands in view 2 (occlusion-tested)
    Xw = _surface_points(kp1, K1, R1, t1, pid1, scene)
    vis, kp2_true = _visible_in_view(Xw, K2, R2, t2, zbuf2, return_projection=True)
    pair = GeneratedPair(
        kp1=kp1, kp2=kp2, K1=K1, K2=K2, size1=(w, h), size2=(w, h), R=R, t=t, E=E,
        xs=np.column_stack([x1, x2]), ys=ys, ratios=m["ratios"], mutuals=m["mutuals"],
        kp2_true=kp2_true, gt_visible=vis, inlier_ratio=float(np.mean(ys < cfg.label_threshold)),
        baseline=baseline, baseline_ratio=ratio, scene=kind,
        images=(out1, out2) if return_images else None,
        meta={"overlap": overlap, "n_kp2": int(m["n_kp2"]), "n_rects": len(scene.rects),
              "photometric": (photo1, photo2), "fixation_depth": zfix})
    return pair, None


def render_pair(rng: np.random.Generator, config: RenderConfig | None = None, *,
                return_images: bool = False) -> GeneratedPair:
    """Render and match one pair, retrying scene / camera draws that are not usable.

    Args:
        rng: the random generator (consumed).
        config: a :class:`RenderConfig` (default: ``RenderConfig()``).
        return_images: keep the two rendered uint8 images in ``GeneratedPair.images``.

    Raises:
        RenderGenerationError: after ``config.max_retries`` unusable draws.
    """
    cfg = config if config is not None else RenderConfig()
    if not isinstance(cfg, RenderConfig):
        raise TypeError(f"config must be a RenderConfig, got {type(cfg).__name__}")
    textures = load_textures()
    reasons = []
    for attempt in range(cfg.max_retries):
        pair, why = _try_pair(rng, cfg, textures, return_images)
        if pair is not None:
            pair.meta["retries"] = attempt
            return pair
        reasons.append(why)
    raise RenderGenerationError(f"no usable pair in {cfg.max_retries} attempts: {reasons}")


def generate_rendered_pairs(seed: int, count: int, config: RenderConfig | None = None,
                            start: int = 0, *, return_images: bool = False
                            ) -> list[GeneratedPair]:
    """Deterministic list of pairs ``start .. start + count - 1``; pair ``i`` depends only on
    ``(seed, i)`` (``np.random.SeedSequence(seed, spawn_key=(i,))``)."""
    if int(count) < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    return [render_pair(pair_rng(seed, i), config, return_images=return_images)
            for i in range(int(start), int(start) + int(count))]
