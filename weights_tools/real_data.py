"""Real photographs with pseudo ground truth by structure from motion, as YFCC100M's was made.

Each source in ``weights_tools/real_sources.json`` names a public repository, a commit, the
folder of images in it, the license, and the split (``train`` or ``val``; a validation scene
is never trained on). A scene is built in two steps:

    python -m weights_tools.real_data extract SOURCE --git-dir DIR --out data/real
    python -m weights_tools.real_data build data/real/SOURCE
    python -m weights_tools.real_data export data/real/A data/real/B --out real-train.hdf5

``extract`` copies the images at ``commit:path`` of a git checkout (``--git-dir``), with their
EXIF orientation applied and the long side at most 1024 px, into ``SCENE/raw/``, and writes
``SCENE/source.json`` (the source entry plus each image's blob SHA-1). ``build`` runs COLMAP
(pycolmap: its own SIFT, exhaustive matching and geometric verification, so that the pseudo
ground truth owes nothing to bclfilter) on ``raw/``, keeps the largest model, filters its
points (track length, reprojection error, triangulation angle), undistorts the images to
PINHOLE cameras, and writes the scene in the format of the ``images:`` suites:
``SCENE/*.jpg``, ``SCENE/cameras.json`` and ``SCENE/pairs.json``, the pairs chosen by
covisibility (the share of the smaller image's points the two images both see, MegaDepth's
overlap score, with the median triangulation angle of those points). The built scene is
then ``bclfilter bench --suite images:data/real/SOURCE --gaps covisible``, and ``export``
writes the pairs of training scenes, matched by SIFT in each style (plain, ratio 0.8, mutual
nearest neighbour), as OANet-layout HDF5 (``weights_tools.train --h5``). The built data live
outside git: they are rebuilt from the manifest.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = ["STYLES", "FilterConfig", "PairConfig", "Source", "build_scene", "covisible_pairs",
           "export_pairs", "extract_images", "filter_points", "load_sources", "pinhole_cameras"]

MANIFEST = Path(__file__).with_name("real_sources.json")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
SPLITS = ("train", "val")


@dataclass(frozen=True)
class Source:
    """One public collection of photos of one scene (an entry of ``real_sources.json``)."""

    id: str
    repo: str
    commit: str
    path: str
    license: str
    split: str
    kind: str
    note: str = ""

    def __post_init__(self):
        if self.split not in SPLITS:
            raise ValueError(f"source {self.id}: split must be one of {SPLITS}, got "
                             f"{self.split!r}")
        if len(self.commit) < 7 or any(c not in "0123456789abcdef" for c in self.commit):
            raise ValueError(f"source {self.id}: commit must be a hex git revision, got "
                             f"{self.commit!r}")


def load_sources(path: str | Path = MANIFEST) -> dict[str, Source]:
    """The manifest's sources by id (unknown or missing keys raise ``TypeError``)."""
    entries = json.loads(Path(path).read_text())["sources"]
    sources = {e["id"]: Source(**e) for e in entries}
    if len(sources) != len(entries):
        raise ValueError(f"{path}: duplicate source ids")
    return sources


# ----------------------------------------------------------------------------- extract


def _git(git_dir: Path, *args: str) -> bytes:
    return subprocess.run(["git", "--git-dir", str(git_dir), *args], check=True,
                          capture_output=True).stdout


def extract_images(git_dir: str | Path, source: Source, out: str | Path, *,
                   max_side: int = 1024) -> dict:
    """Write the source's images (orientation applied, long side <= ``max_side``) to
    ``out/raw/`` and ``out/source.json``.

    Returns:
        The ``source.json`` content: the source entry, ``max_side``, ``images`` (name -> the
        blob's SHA-1 in the repository), ``focal_px`` (name -> the focal length in pixels of
        the written image, from the EXIF 35 mm equivalent, where the file has one) and
        ``unreadable`` (files whose bytes the checkout lacks, skipped).
    """
    git_dir, out = Path(git_dir), Path(out)
    names = [n for n in _git(git_dir, "ls-tree", "-r", "--name-only", source.commit, "--",
                             source.path).decode().splitlines()
             if n.lower().endswith(IMAGE_SUFFIXES)]
    if not names:
        raise ValueError(f"{source.repo}@{source.commit}:{source.path} holds no images")
    raw = out / "raw"
    raw.mkdir(parents=True, exist_ok=True)
    blobs, focals, missing = {}, {}, []
    for name in sorted(names):
        try:
            data = _git(git_dir, "cat-file", "blob", f"{source.commit}:{name}")
        except subprocess.CalledProcessError:   # a blob the checkout does not hold (LFS, size)
            missing.append(name)
            continue
        # cv2.imdecode applies the EXIF orientation (IMREAD_COLOR without IGNORE_ORIENTATION)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{source.repo}@{source.commit}:{name} is not a readable image "
                             f"({len(data)} bytes)")
        scale = max_side / max(img.shape[:2])
        if scale < 1:
            img = cv2.resize(img, (round(img.shape[1] * scale), round(img.shape[0] * scale)),
                             interpolation=cv2.INTER_AREA)
        stem = Path(name).stem
        cv2.imwrite(str(raw / f"{stem}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        blob = _git(git_dir, "rev-parse", f"{source.commit}:{name}")
        blobs[f"{stem}.jpg"] = blob.decode().strip()
        f35 = _focal_35mm(data)
        if f35:
            focals[f"{stem}.jpg"] = round(f35 / 36.0 * max(img.shape[:2]), 2)
    if len(blobs) < 2:
        raise ValueError(f"{source.repo}@{source.commit}:{source.path}: {len(blobs)} readable "
                         f"images of {len(names)}")
    meta = {"source": asdict(source), "max_side": max_side, "images": blobs,
            "focal_px": focals, "unreadable": missing}
    (out / "source.json").write_text(json.dumps(meta, indent=1))
    return meta


def _focal_35mm(data: bytes) -> float | None:
    """EXIF ``FocalLengthIn35mmFilm`` of an image file, or ``None``. Re-encoding drops the
    EXIF block COLMAP would read its focal prior from, so the prior travels in source.json."""
    import io

    from PIL import Image

    try:
        exif = Image.open(io.BytesIO(data)).getexif().get_ifd(0x8769)   # the Exif IFD
    except Exception:  # noqa: BLE001 - no or broken EXIF: no prior
        return None
    value = exif.get(0xA405)                                            # FocalLengthIn35mmFilm
    return float(value) if value else None


# ----------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class FilterConfig:
    """Which SfM points are trusted: seen in ``min_track`` images or more, mean reprojection
    error at most ``max_error_px``, largest triangulation angle at least ``min_angle_deg``."""

    min_track: int = 3
    max_error_px: float = 1.0
    min_angle_deg: float = 2.0


@dataclass(frozen=True)
class PairConfig:
    """Which image pairs are kept: at least ``min_shared`` trusted points in common, an
    overlap score (shared over the smaller image's trusted points) of at least
    ``min_overlap``, a median triangulation angle of the shared points of at least
    ``min_angle_deg``; at most ``max_pairs`` per scene, spread evenly over the overlap."""

    min_shared: int = 30
    min_overlap: float = 0.1
    min_angle_deg: float = 1.0
    max_pairs: int = 300


def _pose(image) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` with ``X_cam = R X_world + t`` (pycolmap 3.x property, 4.x method)."""
    rigid = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    return (np.asarray(rigid.rotation.matrix(), np.float64),
            np.asarray(rigid.translation, np.float64))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between the rows of ``a`` and ``b`` ``(M, 3)``, degrees."""
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def filter_points(points: dict[int, tuple[np.ndarray, list[int], float]],
                  centres: dict[int, np.ndarray], config: FilterConfig = FilterConfig()
                  ) -> dict[int, list[int]]:
    """The trusted points.

    Args:
        points: point id -> ``(xyz (3,), image ids of its track, mean reprojection error px)``.
        centres: image id -> camera centre ``(3,)`` in world coordinates.
    Returns:
        point id -> the image ids that see it, for the points ``config`` keeps.
    """
    kept = {}
    for pid, (xyz, track, error) in points.items():
        ids = sorted(set(track))
        if len(ids) < config.min_track or not error <= config.max_error_px:
            continue
        rays = np.stack([xyz - centres[i] for i in ids])
        i, j = np.triu_indices(len(ids), 1)
        if _angle_deg(rays[i], rays[j]).max() >= config.min_angle_deg:
            kept[pid] = ids
    return kept


def covisible_pairs(tracks: dict[int, list[int]], points: dict[int, np.ndarray],
                    centres: dict[int, np.ndarray], config: PairConfig = PairConfig()
                    ) -> list[dict]:
    """Image pairs chosen by covisibility.

    Args:
        tracks: trusted point id -> image ids (``filter_points``).
        points: point id -> ``xyz (3,)``. centres: image id -> camera centre ``(3,)``.
    Returns:
        ``[{"images": (i, j), "shared": k, "overlap": o, "angle_deg": a}, ...]`` with
        ``i < j``, sorted by overlap (descending), thinned evenly to ``config.max_pairs``.
    """
    seen: dict[int, int] = {}
    shared: dict[tuple[int, int], list[int]] = {}
    for pid, ids in tracks.items():
        for a in ids:
            seen[a] = seen.get(a, 0) + 1
        for x in range(len(ids)):
            for y in range(x + 1, len(ids)):
                shared.setdefault((ids[x], ids[y]), []).append(pid)
    out = []
    for (a, b), pids in sorted(shared.items()):
        if len(pids) < config.min_shared:
            continue
        overlap = len(pids) / min(seen[a], seen[b])
        xyz = np.stack([points[p] for p in pids])
        angle = float(np.median(_angle_deg(xyz - centres[a], xyz - centres[b])))
        if overlap >= config.min_overlap and angle >= config.min_angle_deg:
            out.append({"images": (a, b), "shared": len(pids), "overlap": round(overlap, 4),
                        "angle_deg": round(angle, 3)})
    out.sort(key=lambda p: (-p["overlap"], p["images"]))
    if len(out) > config.max_pairs:
        pick = np.unique(np.linspace(0, len(out) - 1, config.max_pairs).round().astype(int))
        out = [out[k] for k in pick]
    return out


def pinhole_cameras(rec) -> dict[str, dict]:
    """``cameras.json``'s entries of an undistorted (PINHOLE) pycolmap reconstruction: ``K`` in
    OpenCV's pixel-centre convention (COLMAP's principal point minus 0.5), ``R``, ``t``."""
    cams = {}
    for image_id in sorted(rec.reg_image_ids()):
        image = rec.image(image_id)
        cam = rec.camera(image.camera_id)
        if cam.model_name != "PINHOLE":
            raise ValueError(f"image {image.name}: camera model {cam.model_name}, expected "
                             "PINHOLE (undistort first)")
        fx, fy, cx, cy = (float(v) for v in cam.params)
        R, t = _pose(image)
        cams[image.name] = {"K": [[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]],
                            "R": R.tolist(), "t": t.tolist(), "width": int(cam.width),
                            "height": int(cam.height)}
    return cams


def _reconstruct(scene: Path, meta: dict, num_threads: int, seed: int) -> Path:
    """COLMAP on ``raw/``; the largest model, undistorted into ``sfm/undistorted``."""
    import pycolmap

    from bclfilter.colmap import reconstruct

    raw, work = scene / "raw", scene / "sfm"
    sizes = {cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_8).shape for p in raw.glob("*.jpg")}
    focals = set(meta.get("focal_px", {}).values())
    # one camera for all images only when they share a size (and, with EXIF, a focal length)
    single = len(sizes) == 1 and len(focals) <= 1
    params = None
    if single and focals and len(meta["focal_px"]) == len(meta["images"]):
        h, w = cv2.imread(str(next(raw.glob("*.jpg")))).shape[:2]
        params = f"{focals.pop()},{w / 2},{h / 2},0"          # SIMPLE_RADIAL: f, cx, cy, k
    res = reconstruct(raw, work, verification="colmap", single_camera=single, overwrite=True,
                      camera_params=params, num_threads=num_threads, seed=seed,
                      progress=False)
    if not res["reconstructions"]:
        raise RuntimeError(f"{scene}: COLMAP registered no model")
    k, _ = max(res["reconstructions"].items(), key=lambda kv: kv[1].num_reg_images())
    undistorted = work / "undistorted"
    shutil.rmtree(undistorted, ignore_errors=True)
    pycolmap.undistort_images(str(undistorted), str(res["sparse"] / str(k)), str(raw))
    return undistorted


def build_scene(scene: str | Path, *, filters: FilterConfig = FilterConfig(),
                pairs: PairConfig = PairConfig(), num_threads: int = -1, seed: int = 0,
                reuse_model: bool = False) -> dict:
    """``raw/`` -> the undistorted ``*.jpg``, ``cameras.json``, ``pairs.json`` (module
    docstring). ``reuse_model`` keeps an existing ``sfm/undistorted`` model and only
    filters and chooses the pairs again.

    Returns:
        The summary written into ``pairs.json``: images registered, points kept, pairs.
    """
    import pycolmap

    scene = Path(scene)
    meta = json.loads((scene / "source.json").read_text())
    undistorted = scene / "sfm" / "undistorted"
    if not (reuse_model and (undistorted / "sparse").is_dir()):
        undistorted = _reconstruct(scene, meta, num_threads, seed)
    rec = pycolmap.Reconstruction(str(undistorted / "sparse"))
    centres = {i: np.asarray(rec.image(i).projection_center(), np.float64)
               for i in rec.reg_image_ids()}
    raw_points = {pid: (np.asarray(p.xyz, np.float64),
                        [el.image_id for el in p.track.elements], float(p.error))
                  for pid, p in rec.points3D.items()}
    tracks = filter_points(raw_points, centres, filters)
    chosen = covisible_pairs(tracks, {p: v[0] for p, v in raw_points.items()}, centres, pairs)
    for old in scene.glob("*.jpg"):          # the scene's images lie beside cameras.json
        old.unlink()
    for img in (undistorted / "images").iterdir():
        shutil.copy2(img, scene / img.name)
    cams = pinhole_cameras(rec)
    (scene / "cameras.json").write_text(json.dumps(
        {"scene": meta["source"]["id"],
         "convention": "X_cam = R @ X_world + t; pixels, OpenCV centre convention; no "
                       "distortion (undistorted by COLMAP)",
         "cameras": cams}, indent=1))
    name = {i: rec.image(i).name for i in rec.reg_image_ids()}
    summary = {"source": meta["source"]["id"], "images": len(meta["images"]),
               "registered": len(cams), "points": len(raw_points), "trusted_points": len(tracks),
               "filters": asdict(filters), "pair_rule": asdict(pairs),
               "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
               "pairs": [{**p, "images": [name[p["images"][0]], name[p["images"][1]]]}
                         for p in chosen]}
    (scene / "pairs.json").write_text(json.dumps(summary, indent=1))
    return summary


#: Matching styles of the training pairs: name -> (features, matcher, keypoints per image).
#: ``None`` keypoints: ``export_pairs``'s ``n_features``. The learned ones need the
#: ``learned`` extra (DISK, LightGlue; ALIKED also a torchvision built for the torch).
STYLES = {"nn": ("sift", "nn", None), "ratio": ("sift", "ratio", None),
          "mutual": ("sift", "mutual", None), "disk-mutual": ("disk", "mutual", 2048),
          "disk-lightglue": ("disk", "lightglue", 2048),
          "aliked-mutual": ("aliked", "mutual", 2048),
          "aliked-lightglue": ("aliked", "lightglue", 2048)}


def export_pairs(scenes, out: str | Path, *, styles=("nn", "ratio", "mutual"),
                 n_features: int = 2000,
                 cache_directory=None) -> dict[str, int]:
    """The covisible pairs of built scenes, matched in each style, as an OANet-layout HDF5
    file for ``weights_tools.train --h5`` (labels: ``ys`` under the SfM pose).

    Args:
        scenes: built scene folders (``build_scene``). styles: keys of ``STYLES``.
    Returns:
        Pairs written per ``"scene/style"``.
    """
    from bclfilter.bench.hdf5 import PairRecord, write_pairs
    from bclfilter.bench.images import COVISIBLE, load_images_suite

    unknown = [s for s in styles if s not in STYLES]
    if unknown:
        raise ValueError(f"unknown matching style(s) {unknown}; expected some of {list(STYLES)}")
    records, counts = [], {}
    for scene in scenes:
        for style in styles:
            features, matcher, n = STYLES[style]
            suite = load_images_suite(str(scene), gaps=COVISIBLE, features=features,
                                      matcher=matcher, n_features=n or n_features,
                                      cache_directory=cache_directory)
            for q in suite:
                records.append(PairRecord(
                    xs=q.xs, ys=q.ys, R=q.R, t=q.t, ratios=q.ratios, mutuals=q.mutuals,
                    cx1=q.K1[0, 2], cy1=q.K1[1, 2], cx2=q.K2[0, 2], cy2=q.K2[1, 2],
                    f1=[q.K1[0, 0], q.K1[1, 1]], f2=[q.K2[0, 0], q.K2[1, 1]]))
            counts[f"{Path(scene).name}/{style}"] = len(suite)
    write_pairs(out, records)
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m weights_tools.real_data",
                                 description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("extract", help="a source's images from a git checkout into OUT/ID/raw")
    ex.add_argument("source", help="a source id of real_sources.json")
    ex.add_argument("--git-dir", required=True, type=Path, help="the repository's .git folder")
    ex.add_argument("--out", required=True, type=Path, help="folder of the built scenes")
    ex.add_argument("--max-side", type=int, default=1024)
    bu = sub.add_parser("build", help="COLMAP, filter, undistort, cameras.json, pairs.json")
    bu.add_argument("scene", type=Path)
    bu.add_argument("--threads", type=int, default=-1)
    bu.add_argument("--max-pairs", type=int, default=PairConfig.max_pairs)
    bu.add_argument("--reuse-model", action="store_true",
                    help="keep sfm/undistorted; only filter and choose the pairs again")
    xp = sub.add_parser("export", help="built scenes' pairs, matched, as OANet HDF5 for training")
    xp.add_argument("scenes", nargs="+", type=Path)
    xp.add_argument("--out", required=True, type=Path)
    xp.add_argument("--styles", default="nn,ratio,mutual",
                    help=f"comma list of {','.join(STYLES)} (default: the three SIFT ones)")
    args = ap.parse_args(argv)
    if args.cmd == "extract":
        src = load_sources()[args.source]
        meta = extract_images(args.git_dir, src, args.out / src.id, max_side=args.max_side)
        print(f"{src.id}: {len(meta['images'])} images -> {args.out / src.id / 'raw'}")
    elif args.cmd == "export":
        counts = export_pairs(args.scenes, args.out, styles=args.styles.split(","))
        print(f"{sum(counts.values())} pairs -> {args.out}: {counts}")
    else:
        s = build_scene(args.scene, num_threads=args.threads, reuse_model=args.reuse_model,
                        pairs=PairConfig(max_pairs=args.max_pairs))
        print(f"{s['source']}: {s['registered']} / {s['images']} images registered, "
              f"{s['trusted_points']} of {s['points']} points trusted, {len(s['pairs'])} pairs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
