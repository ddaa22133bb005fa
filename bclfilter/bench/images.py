"""Real image pairs with ground-truth cameras: scene folders of ``*.jpg`` + ``cameras.json``.

A scene folder holds images and a ``cameras.json``::

    {"scene": "fountain-P11",
     "cameras": {"0000.jpg": {"K": 3x3 pixels, "R": 3x3, "t": 3, "width": W, "height": H},
                 ...}}

with ``X_cam = R @ X_world + t``, ``K`` in OpenCV's pixel-centre convention (the centre of the
top-left pixel is ``(0, 0)``) and no lens distortion. The relative pose of a pair ``(i, j)``
is ``R_ij = R_j @ R_i.T``, ``t_ij = t_j - R_ij @ t_i`` (camera ``i`` to camera ``j``).

The package ships three downscaled Strecha scenes in this format
(:func:`strecha_mini_dir`, see ``assets/strecha/PROVENANCE.md``).

The ``images:`` benchmark suite (:func:`load_images_suite`, ``load_suite("images:DIR")``)
pairs the images of each scene that are ``gap`` apart in file-name order, extracts SIFT
(default 2000 features, ``contrastThreshold=1e-5``, OpenCV's other defaults) on the grayscale
image, matches image 1 to image 2 by plain nearest neighbour (L2) and optionally keeps only
Lowe-ratio and / or mutual matches. Ground truth per match, under ``E = [t]x R`` of the pair:
``ys``, the squared symmetric epipolar distance in NORMALIZED coordinates (the protocol's
label, inlier if ``ys < 1e-4``, as in every other suite), and ``sampson_px``, the Sampson
distance in PIXELS under ``F = K2^-T E K1^-1`` (:meth:`ImagePair.gt_inliers_px`).

Features are cached per image under ``<cache_dir>/image-features/`` in a file named by a hash
of the image file's bytes, the SIFT parameters and the OpenCV version.

``features="orb" | "disk" | "aliked"`` and ``matcher="lightglue"`` (DISK / ALIKED, the
``learned`` extra) take the keypoints and matches from :mod:`bclfilter.features` instead
(cached in the same folder, per image and extractor); the SIFT path above stays as it is.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bclfilter.bench.pairs import INLIER_THRESHOLD, Suite, SuitePair, cache_dir
from bclfilter.geometry import normalize_keypoints

__all__ = [
    "DEFAULT_CONTRAST_THRESHOLD",
    "DEFAULT_GAPS",
    "DEFAULT_N_FEATURES",
    "STRECHA_MINI",
    "Camera",
    "ImageFeatures",
    "ImagePair",
    "Scene",
    "downscale_scene",
    "extract_features",
    "find_scenes",
    "load_images_suite",
    "load_scene",
    "make_pair",
    "match_features",
    "parse_gaps",
    "relative_pose",
    "rescale_intrinsics",
    "strecha_mini_dir",
]

#: Pair gaps (index differences in file-name order) of the ``images:`` suites by default.
DEFAULT_GAPS = (2, 3, 4)
#: SIFT settings of the shared Strecha baselines.
DEFAULT_N_FEATURES = 2000
DEFAULT_CONTRAST_THRESHOLD = 1e-5
#: ``images:strecha-mini`` names the shipped set.
STRECHA_MINI = "strecha-mini"
#: ``gaps`` value of the pairs a scene's ``pairs.json`` lists (bucketed by scene).
COVISIBLE = "covisible"

_FEATURE_FORMAT = 1


def strecha_mini_dir() -> Path:
    """The shipped Strecha mini set: ``assets/strecha/<scene>/`` (640 px long side)."""
    return Path(__file__).resolve().parents[1] / "assets" / "strecha"


def rescale_intrinsics(K, sx: float, sy: float) -> np.ndarray:
    """``K`` of an image resized by ``(sx, sy)`` (new size / old size per axis).

    Pixel-centre convention: the image edge lies at ``-0.5``, so a pixel coordinate maps as
    ``u' = sx * (u + 0.5) - 0.5``; hence ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``
    (skew scales with ``sx``).

    Args:
        K: ``(3, 3)`` intrinsics in pixels.
        sx, sy: scale factors along x (width) and y (height).

    Returns:
        ``(3, 3)`` float64.
    """
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ K


def downscale_scene(src: str | os.PathLike, dst: str | os.PathLike, long_side: int = 640,
                    quality: int = 88) -> dict:
    """Write a downscaled copy of one scene folder (images and rescaled ``cameras.json``).

    Each image is resized with ``cv2.INTER_AREA`` to a long side of ``long_side`` px (the
    other side rounded to the nearest pixel) and written as JPEG of ``quality``; its ``K`` is
    rescaled by :func:`rescale_intrinsics` with the per-axis factors actually applied
    (``new / old`` width and height), ``width`` / ``height`` updated, ``R`` and ``t`` copied.

    Returns:
        The new ``cameras.json`` content.
    """
    import cv2

    src, dst = Path(src), Path(dst)
    meta = json.loads((src / "cameras.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    cams = {}
    for name, cam in sorted(meta["cameras"].items()):
        img = cv2.imread(str(src / name), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"could not read image {src / name}")
        h, w = img.shape[:2]
        if (w, h) != (cam["width"], cam["height"]):
            raise ValueError(f"{src / name}: image is {w}x{h}, cameras.json says "
                             f"{cam['width']}x{cam['height']}")
        s = long_side / max(w, h)
        nw, nh = int(round(w * s)), int(round(h * s))
        small = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
        if not cv2.imwrite(str(dst / name), small, [cv2.IMWRITE_JPEG_QUALITY, int(quality)]):
            raise OSError(f"could not write {dst / name}")
        K = rescale_intrinsics(cam["K"], nw / w, nh / h)
        cams[name] = {"K": K.tolist(), "R": cam["R"], "t": cam["t"], "width": nw,
                      "height": nh}
    out = {k: v for k, v in meta.items() if k != "cameras"}
    out["cameras"] = cams
    (dst / "cameras.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


# ----------------------------------------------------------------------------- scenes


@dataclass(frozen=True)
class Camera:
    """One calibrated image: ``K`` ``(3, 3)`` pixels, ``R`` ``(3, 3)``, ``t`` ``(3,)``
    (``X_cam = R X_world + t``), image ``width`` x ``height``."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int


@dataclass(frozen=True)
class Scene:
    """A scene folder: ``name``, ``path`` and ``cameras`` by image file name (sorted)."""

    name: str
    path: Path
    cameras: dict

    @property
    def images(self) -> list[str]:
        return sorted(self.cameras)


def _matrix(value, shape: tuple, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite numbers of shape {shape}, got shape "
                         f"{arr.shape}")
    return arr


def load_scene(path: str | os.PathLike) -> Scene:
    """Read ``path/cameras.json`` (format: module docstring) and check it.

    Raises:
        FileNotFoundError: no ``cameras.json``, or an image it names is missing.
        ValueError: a malformed entry (the message names the file, image and field).
    """
    path = Path(path)
    meta_path = path / "cameras.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path}: no such file (a scene folder needs images and a "
                                "cameras.json)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_path}: not valid JSON ({exc})") from None
    cams_in = meta.get("cameras") if isinstance(meta, dict) else None
    if not isinstance(cams_in, dict) or not cams_in:
        raise ValueError(f"{meta_path}: expected an object with a non-empty 'cameras' mapping "
                         "of image file name -> {K, R, t, width, height}")
    cams = {}
    for name, cam in cams_in.items():
        where = f"{meta_path}: camera {name!r}"
        if not isinstance(cam, dict):
            raise ValueError(f"{where}: expected an object, got {type(cam).__name__}")
        missing = [k for k in ("K", "R", "t", "width", "height") if k not in cam]
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        K = _matrix(cam["K"], (3, 3), f"{where} K")
        R = _matrix(cam["R"], (3, 3), f"{where} R")
        t = _matrix(cam["t"], (3,), f"{where} t")
        if abs(np.linalg.det(K)) < 1e-12:
            raise ValueError(f"{where}: K is singular")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4):
            raise ValueError(f"{where}: R is not a rotation (R R^T != I)")
        w, h = cam["width"], cam["height"]
        if not all(isinstance(v, int) and v > 0 for v in (w, h)):
            raise ValueError(f"{where}: width and height must be positive integers, got "
                             f"{w!r}, {h!r}")
        if not (path / name).is_file():
            raise FileNotFoundError(f"{where}: image {path / name} not found")
        cams[name] = Camera(K, R, t, w, h)
    return Scene(str(meta.get("scene") or path.name), path, dict(sorted(cams.items())))


def find_scenes(directory: str | os.PathLike) -> list[Scene]:
    """The scene ``directory`` itself (it has a ``cameras.json``), else its sub-folders that
    have one, in name order.

    Raises:
        FileNotFoundError: ``directory`` does not exist or holds no scene.
    """
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"images suite: {d} is not a directory")
    if (d / "cameras.json").is_file():
        return [load_scene(d)]
    scenes = [load_scene(s) for s in sorted(d.iterdir()) if (s / "cameras.json").is_file()]
    if not scenes:
        raise FileNotFoundError(f"images suite: {d} has no cameras.json, nor any sub-folder "
                                "with one")
    return scenes


# ----------------------------------------------------------------------------- features


@dataclass(eq=False)
class ImageFeatures:
    """SIFT (or other, ``features=``) features of one image of ``height`` x ``width`` pixels.

    Attributes:
        keypoints: ``(K, 5)`` float32 ``[x, y, size, angle, response]`` (OpenCV keypoint
            fields: pixel centre convention, ``size`` diameter in px, ``angle`` in degrees;
            ``size`` and ``angle`` NaN for features from :mod:`bclfilter.features`, which
            keeps no frames, ``response`` their detector score).
        descriptors: ``(K, 128)`` float32 (ORB: ``(K, 32)`` uint8).
    """

    name: str
    keypoints: np.ndarray
    descriptors: np.ndarray
    height: int
    width: int

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    def cv_keypoints(self) -> list:
        """The keypoints as ``cv2.KeyPoint`` (x, y, size, angle, response)."""
        import cv2

        return [cv2.KeyPoint(float(x), float(y), float(s), float(a), float(r))
                for x, y, s, a, r in self.keypoints]

    def lafs(self):
        """``(1, K, 2, 3)`` torch float32 local affine frames for kornia (AdaLAM):
        centre ``pt``, scale ``6 * size``, orientation ``-angle`` (degrees)."""
        import torch
        from kornia.feature import laf_from_center_scale_ori

        kp = torch.as_tensor(self.keypoints, dtype=torch.float32)[None]
        return laf_from_center_scale_ori(kp[..., :2], 6.0 * kp[..., 2, None, None],
                                         -kp[..., 3, None])


def _feature_key(data: bytes, n_features: int, contrast_threshold: float) -> str:
    import cv2

    h = hashlib.sha256(data)
    h.update(json.dumps({"n_features": n_features, "contrast_threshold": contrast_threshold,
                         "opencv": cv2.__version__, "format": _FEATURE_FORMAT},
                        sort_keys=True).encode())
    return h.hexdigest()[:24]


def extract_features(path: str | os.PathLike, n_features: int = DEFAULT_N_FEATURES,
                     contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD, *,
                     cache: bool = True, cache_directory: str | os.PathLike | None = None
                     ) -> ImageFeatures:
    """SIFT keypoints and descriptors of the grayscale image at ``path`` (cached).

    Args:
        n_features: ``cv2.SIFT_create(nfeatures=...)``.
        contrast_threshold: ``cv2.SIFT_create(contrastThreshold=...)``.
        cache: read / write ``<cache_directory>/image-features/<hash>.npz``.
        cache_directory: default :func:`bclfilter.bench.pairs.cache_dir`.

    Raises:
        ValueError: the file cannot be decoded as an image.
    """
    import cv2


    path = Path(path)
    data = path.read_bytes()
    key = _feature_key(data, int(n_features), float(contrast_threshold))
    cdir = Path(cache_directory) if cache_directory is not None else cache_dir()
    cfile = cdir / "image-features" / f"{key}.npz"
    if cache and cfile.is_file():
        try:
            with np.load(cfile) as z:
                return ImageFeatures(path.name, z["keypoints"], z["descriptors"],
                                     int(z["hw"][0]), int(z["hw"][1]))
        except (OSError, KeyError, ValueError):  # a damaged cache file is recomputed
            pass
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"{path}: could not decode the file as an image")
    sift = cv2.SIFT_create(nfeatures=int(n_features), contrastThreshold=float(contrast_threshold))
    kps, desc = sift.detectAndCompute(img, None)
    kp = np.array([[k.pt[0], k.pt[1], k.size, k.angle, k.response] for k in kps],
                  np.float32).reshape(-1, 5)
    desc = (np.zeros((0, 128), np.float32) if desc is None else desc.astype(np.float32))
    feats = ImageFeatures(path.name, kp, desc, int(img.shape[0]), int(img.shape[1]))
    if cache:
        try:
            cfile.parent.mkdir(parents=True, exist_ok=True)
            tmp = cfile.with_name(f"{cfile.stem}.part-{os.getpid()}.npz")
            np.savez(tmp, keypoints=kp, descriptors=desc, hw=np.array(img.shape[:2]))
            os.replace(tmp, cfile)
        except OSError as exc:  # a read-only cache must not stop a benchmark
            import warnings

            warnings.warn(f"could not write the feature cache {cfile}: {exc}", stacklevel=2)
    return feats


def match_features(f1: ImageFeatures, f2: ImageFeatures, ratio: float | None = None,
                   mutual: bool = False) -> dict:
    """Nearest-neighbour matches of every keypoint of ``f1`` in ``f2`` (L2 on descriptors).

    Args:
        ratio: keep only matches with ``distance < ratio * second_distance`` (Lowe).
        mutual: keep only mutual nearest neighbours.

    Returns:
        ``{"idx1", "idx2"}`` ``(N,)`` int64 keypoint indices, ``{"distances",
        "second_distances", "ratios"}`` ``(N,)`` float32 (``second_distances`` is ``inf`` and
        the ratio 1 when ``f2`` has one keypoint), ``"mutual"`` ``(N,)`` bool.
    """
    import cv2

    empty = {"idx1": np.zeros(0, np.int64), "idx2": np.zeros(0, np.int64),
             "distances": np.zeros(0, np.float32), "second_distances": np.zeros(0, np.float32),
             "ratios": np.zeros(0, np.float32), "mutual": np.zeros(0, bool)}
    if len(f1) == 0 or len(f2) == 0:
        return empty
    bf = cv2.BFMatcher(cv2.NORM_L2)
    knn = bf.knnMatch(f1.descriptors, f2.descriptors, k=min(2, len(f2)))
    idx1 = np.array([m[0].queryIdx for m in knn], np.int64)
    idx2 = np.array([m[0].trainIdx for m in knn], np.int64)
    d1 = np.array([m[0].distance for m in knn], np.float32)
    d2 = np.array([m[1].distance if len(m) > 1 else np.inf for m in knn], np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(d2 > 0, d1 / d2, 1.0).astype(np.float32)
    back = bf.match(f2.descriptors, f1.descriptors)
    nn21 = np.full(len(f2), -1, np.int64)
    nn21[[m.queryIdx for m in back]] = [m.trainIdx for m in back]
    mut = nn21[idx2] == idx1
    keep = np.ones(len(idx1), bool)
    if ratio is not None:
        keep &= d1 < float(ratio) * d2
    if mutual:
        keep &= mut
    return {"idx1": idx1[keep], "idx2": idx2[keep], "distances": d1[keep],
            "second_distances": d2[keep], "ratios": ratios[keep], "mutual": mut[keep]}


def _package_features(path: Path, features: str, n_features: int,
                      cache_directory: Path | None):
    """``(ImageFeatures, bclfilter.features.Features)`` of one image (no frames: size and
    angle NaN, ``response`` the detector score)."""
    from bclfilter.features import extract_features as extract

    f = extract(path, features, n_features, cache_directory)
    kp = np.full((len(f), 5), np.nan, np.float32)
    kp[:, :2] = f.keypoints
    kp[:, 4] = 0.0 if f.scores is None else f.scores
    return ImageFeatures(path.name, kp, f.descriptors, *f.image_size), f


def _package_matches(f1, f2, matcher: str | None, ratio: float | None, mutual: bool) -> dict:
    """:func:`match_features`' dict from :mod:`bclfilter.features` (``f1``, ``f2`` its
    ``Features``). LightGlue: ``ratios = 1 - score``, every match mutual, ``distances`` the
    descriptor L2 distance and ``second_distances = distances / ratios`` (so that their ratio
    is ``1 - score``, ``inf`` at score 1)."""
    from bclfilter.features.match import match_features as match
    from bclfilter.features.match import nearest_neighbours

    if len(f1) == 0 or len(f2) == 0:
        z = np.zeros(0, np.float32)
        return {"idx1": np.zeros(0, np.int64), "idx2": np.zeros(0, np.int64), "distances": z,
                "second_distances": z, "ratios": z, "mutual": np.zeros(0, bool)}
    if matcher == "lightglue":
        m = match(f1, f2, "lightglue")
        i1, i2 = m.pairs[:, 0], m.pairs[:, 1]
        d1 = np.linalg.norm(np.asarray(f1.descriptors[i1], np.float32)
                            - np.asarray(f2.descriptors[i2], np.float32), axis=1)
        ratios = np.clip(1.0 - m.scores, 0.0, 1.0).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            d2 = np.where(ratios > 0, d1 / ratios, np.inf)
        return {"idx1": i1, "idx2": i2, "distances": d1.astype(np.float32),
                "second_distances": d2.astype(np.float32), "ratios": ratios,
                "mutual": np.ones(len(i1), bool)}
    nn = nearest_neighbours(f1.descriptors, f2.descriptors)
    keep = np.ones(len(nn["pairs"]), bool)
    if ratio is not None:
        keep &= nn["distances"] < float(ratio) * nn["second_distances"]
    if mutual:
        keep &= nn["mutual"]
    return {"idx1": nn["pairs"][keep, 0], "idx2": nn["pairs"][keep, 1],
            "distances": nn["distances"][keep], "second_distances": nn["second_distances"][keep],
            "ratios": nn["ratios"][keep], "mutual": nn["mutual"][keep]}


def _resolve_matching(features: str, matcher: str | None, ratio, mutual: bool):
    """``(ratio, mutual)`` that ``matcher`` stands for; None: the flags as given."""
    from bclfilter.features.extract import EXTRACTORS, check_choice
    from bclfilter.features.match import MATCHERS, check_combination

    check_choice("features", features, EXTRACTORS)
    if matcher is None:
        return ratio, mutual
    check_choice("matcher", matcher, MATCHERS)
    check_combination(features, matcher)
    if mutual and matcher != "mutual" or ratio is not None and matcher != "ratio":
        raise ValueError(f"matcher {matcher!r} conflicts with ratio={ratio!r} / "
                         f"mutual={mutual!r}; give either the matcher or the ratio / mutual "
                         f"options")
    return {"nn": (None, False), "ratio": (ratio if ratio is not None else 0.8, False),
            "mutual": (None, True), "lightglue": (None, False)}[matcher]


# ----------------------------------------------------------------------------- pairs


@dataclass(eq=False)
class ImagePair(SuitePair):
    """A :class:`~bclfilter.bench.pairs.SuitePair` of two real images, with what matchers and
    local-affine methods need. ``N`` matches index the two images' full feature sets.

    Attributes (besides those of ``SuitePair``):
        scene: scene name; image1, image2: file names; gap: index difference.
        features1, features2: all features of each image (:class:`ImageFeatures`).
        idx1, idx2: ``(N,)`` int64 keypoint index of each match in image 1 / 2.
        distances, second_distances: ``(N,)`` float32 descriptor distance to the nearest and
            the second-nearest neighbour in image 2.
        sampson_px: ``(N,)`` float64 Sampson distance (pixels) under the true ``F``.
    """

    scene: str = ""
    image1: str = ""
    image2: str = ""
    gap: int = 0
    features1: ImageFeatures | None = None
    features2: ImageFeatures | None = None
    idx1: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    idx2: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    distances: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    second_distances: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    sampson_px: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))

    @property
    def pts1(self) -> np.ndarray:
        """``(N, 2)`` float64 pixel coordinates of the matches in image 1."""
        return self.features1.keypoints[self.idx1, :2].astype(np.float64)

    @property
    def pts2(self) -> np.ndarray:
        """``(N, 2)`` float64 pixel coordinates of the matches in image 2."""
        return self.features2.keypoints[self.idx2, :2].astype(np.float64)

    @property
    def kp1(self) -> np.ndarray:
        """``(N, 5)`` float32 ``[x, y, size, angle, response]`` of the matches in image 1."""
        return self.features1.keypoints[self.idx1]

    @property
    def kp2(self) -> np.ndarray:
        """``(N, 5)`` float32 keypoint frames of the matches in image 2."""
        return self.features2.keypoints[self.idx2]

    @property
    def desc1(self) -> np.ndarray:
        """``(N, 128)`` float32 descriptors of the matches in image 1."""
        return self.features1.descriptors[self.idx1]

    @property
    def desc2(self) -> np.ndarray:
        """``(N, 128)`` float32 descriptors of the matches in image 2."""
        return self.features2.descriptors[self.idx2]

    @property
    def hw1(self) -> tuple[int, int]:
        """``(height, width)`` of image 1."""
        return (self.features1.height, self.features1.width)

    @property
    def hw2(self) -> tuple[int, int]:
        """``(height, width)`` of image 2."""
        return (self.features2.height, self.features2.width)

    def gt_inliers_px(self, threshold_px: float = 1.0) -> np.ndarray:
        """``(N,)`` bool: Sampson distance under the true ``F`` below ``threshold_px``."""
        return self.sampson_px < float(threshold_px)


def relative_pose(cam1: Camera, cam2: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t (3,))`` from camera 1 to camera 2: ``R_2 R_1^T``, ``t_2 - R t_1``."""
    R = cam2.R @ cam1.R.T
    return R, cam2.t - R @ cam1.t


def _ground_truth(x: np.ndarray, pts1, pts2, R, t, K1, K2) -> tuple[np.ndarray, np.ndarray]:
    import torch
    from kornia.geometry.epipolar import sampson_epipolar_distance

    from bclfilter.geometry import essential_from_pose, symmetric_epipolar_distance

    E = essential_from_pose(torch.as_tensor(R)[None], torch.as_tensor(t)[None])  # (1, 3, 3)
    ys = symmetric_epipolar_distance(torch.as_tensor(x, dtype=torch.float64)[None], E)[0]
    K1i, K2i = torch.linalg.inv(torch.as_tensor(K1)), torch.linalg.inv(torch.as_tensor(K2))
    F = K2i.T @ E[0] @ K1i
    d = sampson_epipolar_distance(torch.as_tensor(pts1)[None], torch.as_tensor(pts2)[None],
                                  F[None], squared=False)[0]
    return ys.numpy(), d.numpy()


def make_pair(index: int, scene: Scene, name1: str, name2: str, f1: ImageFeatures,
              f2: ImageFeatures, gap: int, ratio: float | None = None,
              mutual: bool = False, matches: dict | None = None) -> ImagePair:
    """Match two images of ``scene`` (or take ``matches``, a :func:`match_features` dict) and
    label the matches under the true pose."""
    c1, c2 = scene.cameras[name1], scene.cameras[name2]
    for f, c, n in ((f1, c1, name1), (f2, c2, name2)):
        if (f.width, f.height) != (c.width, c.height):
            raise ValueError(f"{scene.path / n}: image is {f.width}x{f.height}, cameras.json "
                             f"says {c.width}x{c.height}")
    R, t = relative_pose(c1, c2)
    norm = float(np.linalg.norm(t))
    if not norm > 1e-12:
        raise ValueError(f"scene {scene.name}: images {name1} and {name2} have the same camera "
                         "centre; the translation direction is undefined")
    t = t / norm
    m = match_features(f1, f2, ratio=ratio, mutual=mutual) if matches is None else matches
    pts1 = f1.keypoints[m["idx1"], :2].astype(np.float64)
    pts2 = f2.keypoints[m["idx2"], :2].astype(np.float64)
    x = np.c_[normalize_keypoints(pts1, c1.K),
              normalize_keypoints(pts2, c2.K)]
    ys, d_px = _ground_truth(x, pts1, pts2, R, t, c1.K, c2.K)
    ys32 = ys.astype(np.float32)
    return ImagePair(
        index=index, xs=x.astype(np.float32), ys=ys32, R=R, t=t, K1=c1.K, K2=c2.K,
        f1=float(np.mean(np.diag(c1.K)[:2])), f2=float(np.mean(np.diag(c2.K)[:2])),
        inlier_ratio=float(np.mean(ys32 < INLIER_THRESHOLD)) if len(ys32) else 0.0,
        bucket=f"gap {gap}", ratios=m["ratios"], mutuals=m["mutual"].astype(np.float32),
        scene=scene.name, image1=name1, image2=name2, gap=gap, features1=f1, features2=f2,
        idx1=m["idx1"], idx2=m["idx2"], distances=m["distances"],
        second_distances=m["second_distances"], sampson_px=d_px)


# ----------------------------------------------------------------------------- the suite


def parse_gaps(gaps) -> tuple[int, ...]:
    """``"2,3,4"``, ``"2-4"``, an int or a sequence of ints -> sorted unique positive gaps.

    Raises:
        ValueError: anything else (non-integers, gaps < 1, empty).
    """
    if gaps is None:
        return DEFAULT_GAPS
    items: list = []
    if isinstance(gaps, str):
        for part in gaps.replace(" ", "").split(","):
            if not part:
                continue
            lo, sep, hi = part.partition("-")
            try:
                items += list(range(int(lo), int(hi) + 1)) if sep else [int(part)]
            except ValueError:
                raise ValueError(f"gaps: expected integers like '2,3,4' or '2-4', got "
                                 f"{gaps!r}") from None
    elif isinstance(gaps, (int, np.integer)) and not isinstance(gaps, bool):
        items = [int(gaps)]
    elif isinstance(gaps, Sequence):
        for g in gaps:
            if isinstance(g, bool) or not isinstance(g, (int, np.integer)):
                raise ValueError(f"gaps: expected integers, got {g!r} in {gaps!r}")
            items.append(int(g))
    else:
        raise TypeError(f"gaps: expected a string like '2,3,4' or a sequence of ints, got "
                        f"{type(gaps).__name__}")
    if not items or min(items) < 1:
        raise ValueError(f"gaps: expected positive integers, got {gaps!r}")
    return tuple(sorted(set(items)))


def covisible_pairs(scene: Scene) -> list[tuple[str, str]]:
    """The image pairs a scene's ``pairs.json`` lists (``weights_tools.real_data`` writes it
    from the SfM model's covisibility): ``[(name1, name2), ...]``.

    Raises:
        FileNotFoundError: no ``pairs.json``. ValueError: a pair names an image without a
            camera.
    """
    path = scene.path / "pairs.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (--gaps covisible needs the scene's "
                                "pairs.json)")
    out = []
    for entry in json.loads(path.read_text())["pairs"]:
        a, b = entry["images"]
        missing = [n for n in (a, b) if n not in scene.cameras]
        if missing:
            raise ValueError(f"{path}: pair {a, b} names image(s) {missing} that "
                             "cameras.json lacks")
        out.append((a, b))
    return out


def _resolve_dir(spec: str) -> Path:
    return strecha_mini_dir() if spec == STRECHA_MINI else Path(spec).expanduser()


def load_images_suite(spec: str, *, gaps=None, ratio: float | None = None, mutual: bool = False,
                      n_features: int = DEFAULT_N_FEATURES,
                      contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
                      limit: int | None = None, cache: bool = True,
                      cache_directory: str | os.PathLike | None = None,
                      progress: bool = False, features: str = "sift",
                      matcher: str | None = None) -> Suite:
    """The ``images:SPEC`` suite: all pairs ``gap`` apart of the scenes under ``SPEC``.

    Args:
        spec: a scene folder, a folder of scene folders, or ``"strecha-mini"`` (the shipped
            set, :func:`strecha_mini_dir`).
        gaps: see :func:`parse_gaps`; default ``(2, 3, 4)``; ``"covisible"``: the pairs each
            scene's ``pairs.json`` lists (:func:`covisible_pairs`).
        ratio: Lowe ratio test on the nearest-neighbour matches (None: plain NN).
        mutual: keep only mutual nearest neighbours.
        n_features, contrast_threshold: SIFT settings (``n_features`` for the others too).
        limit: the first ``limit`` pairs (order: scene, gap, first image).
        cache, cache_directory: the per-image feature cache.
        progress: a tqdm bar over the images.
        features: ``"sift"`` (the code above), or ``"orb"``, ``"disk"``, ``"aliked"`` through
            :mod:`bclfilter.features` (DISK / ALIKED: the ``learned`` extra).
        matcher: None (nearest neighbour, then ``ratio`` / ``mutual``), or ``"nn"``,
            ``"ratio"`` (Lowe, ``ratio`` or 0.8), ``"mutual"``, ``"lightglue"`` (DISK /
            ALIKED features); a matcher with a conflicting ``ratio`` / ``mutual`` is an error.

    Returns:
        A :class:`~bclfilter.bench.pairs.Suite` of :class:`ImagePair`, buckets ``"gap 2"``, ...
        (with ``gaps="covisible"``: one bucket per scene, the scene's name)

    Raises:
        FileNotFoundError: no such folder, no scene in it, or an image is missing.
        ValueError: malformed ``cameras.json``, bad ``gaps`` / ``ratio`` / ``features`` /
            ``matcher``, a scene with fewer images than the smallest gap needs.
        MissingExtraError (an ImportError): DISK / ALIKED / LightGlue without the extra.
    """
    covisible = isinstance(gaps, str) and gaps.strip() == COVISIBLE
    gap_list = () if covisible else parse_gaps(gaps)
    if ratio is not None and not (isinstance(ratio, (int, float)) and 0 < ratio <= 1):
        raise ValueError(f"ratio must be a number in (0, 1] or None, got {ratio!r}")
    if not isinstance(mutual, bool):
        raise TypeError(f"mutual must be a bool, got {type(mutual).__name__}")
    ratio, mutual = _resolve_matching(features, matcher, ratio, mutual)
    if features != "sift":
        from bclfilter.features.extract import check_n_features, require_learned

        check_n_features(n_features)
        if features in ("disk", "aliked"):
            require_learned(features)  # before any work
            if matcher == "lightglue":
                require_learned("lightglue", features)
    scenes = find_scenes(_resolve_dir(spec))
    plan = []
    for sc in scenes:
        if covisible:
            plan += [(sc, a, b, 0) for a, b in covisible_pairs(sc)]
            continue
        names = sc.images
        for g in gap_list:
            plan += [(sc, names[i], names[i + g], g) for i in range(len(names) - g)]
    if not plan:
        chosen = "covisible pairs (pairs.json)" if covisible else f"gaps {list(gap_list)}"
        raise ValueError(f"images:{spec}: no image pairs with {chosen} (scenes have "
                         f"{[len(s.images) for s in scenes]} images)")
    if limit is not None:
        plan = plan[:limit]
    needed = list(dict.fromkeys((sc.path / n) for sc, a, b, _ in plan for n in (a, b)))
    it = needed
    if progress:
        from tqdm import tqdm

        it = tqdm(needed, desc=f"{features.upper()} images:{spec}", unit="image", leave=False)
    if features == "sift":
        feats = {p: extract_features(p, n_features, contrast_threshold, cache=cache,
                                     cache_directory=cache_directory) for p in it}
        pairs = [make_pair(k, sc, a, b, feats[sc.path / a], feats[sc.path / b], g, ratio,
                           mutual) for k, (sc, a, b, g) in enumerate(plan)]
    else:
        cdir = None
        if cache:
            cdir = (Path(cache_directory) if cache_directory is not None else cache_dir())
            cdir = cdir / "image-features"
        both = {p: _package_features(p, features, n_features, cdir) for p in it}
        pairs = [make_pair(k, sc, a, b, both[sc.path / a][0], both[sc.path / b][0], g,
                           matches=_package_matches(both[sc.path / a][1], both[sc.path / b][1],
                                                    matcher, ratio, mutual))
                 for k, (sc, a, b, g) in enumerate(plan)]
    matching = "plain nearest neighbour" + (f", Lowe ratio {ratio:g}" if ratio else "") + (
        ", mutual" if mutual else "")
    if matcher == "lightglue":
        matching = "LightGlue"
    which = "covisible pairs (pairs.json)" if covisible else \
        f"pairs {list(gap_list)} images apart"
    extracted = f"SIFT {n_features} (contrastThreshold {contrast_threshold:g})" \
        if features == "sift" else f"{features.upper()} {n_features}"
    desc = (f"{len(scenes)} scene(s) ({', '.join(s.name for s in scenes)}), {which}, "
            f"{extracted}, {matching}")
    info = {"path": str(_resolve_dir(spec)), "scenes": [s.name for s in scenes],
            "gaps": COVISIBLE if covisible else list(gap_list), "ratio": ratio,
            "mutual": mutual, "n_features": n_features,
            "contrast_threshold": contrast_threshold, "images": len(needed),
            "labels": "ys: squared symmetric epipolar distance (normalized), inlier < 1e-4; "
                      "sampson_px: Sampson distance in pixels"}
    if features != "sift":  # the SIFT suites' info stays as it was
        info.update(features=features, matcher=matcher)
    buckets = tuple(f"gap {g}" for g in gap_list)
    if covisible:  # one bucket per scene: the held-out scenes are judged one by one
        buckets = tuple(s.name for s in scenes)
        for p in pairs:
            p.bucket = p.scene
    return Suite(f"images:{spec}", desc, buckets, pairs, info)
