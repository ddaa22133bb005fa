"""The whole structure-from-motion pipeline on a folder of photos, with pycolmap.

    result = reconstruct("photos/", "out/")                      # bclfilter verification
    result = reconstruct("photos/", "out_colmap/", verification="colmap")   # for comparison

Steps: SIFT extraction (``pycolmap.extract_features``), exhaustive or sequential matching
(``pycolmap.match_exhaustive`` / ``match_sequential``) with COLMAP's geometric verification
switched off (``FeatureMatchingOptions.skip_geometric_verification``: the raw matches land in
the ``matches`` table and no ``two_view_geometries`` row is written), then
``bclfilter.colmap.verify_database`` writes the verified rows, then incremental mapping
(``pycolmap.incremental_mapping``). ``verification="colmap"`` keeps COLMAP's verification in
the matcher instead. The output is a normal COLMAP project: ``OUT/database.db`` and
``OUT/sparse/0, 1, ...`` (``cameras.bin``, ``images.bin``, ``points3D.bin``), largest model first.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from bclfilter.colmap._deps import require_pycolmap
from bclfilter.colmap.verify import verify_database

__all__ = ["reconstruct", "MATCHERS", "VERIFICATIONS"]

MATCHERS = ("exhaustive", "sequential")
VERIFICATIONS = ("bclfilter", "colmap")


def reconstruct(image_dir: str | os.PathLike, out_dir: str | os.PathLike, *,
                camera_model: str = "SIMPLE_RADIAL", camera_params: str | None = None,
                single_camera: bool = False, matcher: str = "exhaustive",
                verification: str = "bclfilter", max_image_size: int = 3200,
                max_num_features: int = 8192, overlap: int = 10, min_inliers: int = 15,
                threshold: float = 1.0, workers: int = 0, ray_address: str | None = None,
                weights=None, threads: int | None = None, num_threads: int = -1,
                seed: int = 0, overwrite: bool = False,
                progress: bool = True) -> dict:
    """Reconstruct cameras and points from the photos in ``image_dir`` into ``out_dir``.

    Args:
        image_dir: a folder of images (searched recursively, as COLMAP does).
        out_dir: where ``database.db`` and ``sparse/<k>/`` go; must not hold a database
            already unless ``overwrite``.
        camera_model: a COLMAP camera model name (``SIMPLE_RADIAL``, ``PINHOLE``, ``OPENCV``...).
        camera_params: COLMAP's comma-separated parameters of that model (e.g. ``"fx,fy,cx,cy"``
            for ``PINHOLE``, COLMAP's pixel convention: the top-left pixel's centre is (0.5,
            0.5)); given, the cameras are calibrated (prior focal length) and bclfilter
            estimates essential matrices. Otherwise EXIF or COLMAP's guess (module
            ``bclfilter.colmap.verify`` says what bclfilter then does).
        single_camera: one camera shared by all images (``CameraMode.SINGLE``).
        matcher: ``"exhaustive"`` or ``"sequential"`` (``overlap`` neighbours per image).
        verification: ``"bclfilter"`` or ``"colmap"`` (COLMAP's own, for comparison).
        max_image_size, max_num_features: SIFT extraction.
        min_inliers, threshold, workers, ray_address, weights, threads: of
            ``verify_database``.
        num_threads: COLMAP's threads (-1: all). seed: COLMAP's random seed.
        progress: progress bar of the verification.

    Returns:
        ``{"reconstructions": {k: pycolmap.Reconstruction}, "database": Path, "sparse": Path,
        "verify": summary or None, "seconds": {"extract", "match", "verify", "map"}}``.
    """
    pycolmap = require_pycolmap()
    image_dir, out_dir = Path(image_dir), Path(out_dir)
    if not image_dir.is_dir():
        raise ValueError(f"image_dir must be a folder of images, got {image_dir}")
    if matcher not in MATCHERS:
        raise ValueError(f"matcher must be one of {MATCHERS}, got {matcher!r}")
    if verification not in VERIFICATIONS:
        raise ValueError(f"verification must be one of {VERIFICATIONS}, got {verification!r}")
    try:
        pycolmap.CameraModelId(camera_model)
    except Exception as exc:
        raise ValueError(f"camera_model must be a COLMAP camera model name (SIMPLE_RADIAL, "
                         f"PINHOLE, OPENCV, ...), got {camera_model!r}") from exc
    db_path = out_dir / "database.db"
    sparse = out_dir / "sparse"
    if db_path.exists():
        if not overwrite:
            raise ValueError(f"{db_path} exists already; pass overwrite=True (--overwrite) or "
                             f"choose another output folder")
        db_path.unlink()
        shutil.rmtree(sparse, ignore_errors=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    sparse.mkdir(exist_ok=True)
    pycolmap.set_random_seed(seed)
    seconds = {}

    t = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    if camera_params:
        reader.camera_params = camera_params
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    extraction.max_image_size = max_image_size
    extraction.sift.max_num_features = max_num_features
    mode = pycolmap.CameraMode.SINGLE if single_camera else pycolmap.CameraMode.AUTO
    pycolmap.extract_features(db_path, image_dir, camera_mode=mode, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    seconds["extract"] = time.perf_counter() - t

    t = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    matching.skip_geometric_verification = verification == "bclfilter"
    geometry = pycolmap.TwoViewGeometryOptions()
    geometry.min_num_inliers = min_inliers
    geometry.ransac.random_seed = seed
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(db_path, matching_options=matching,
                                  verification_options=geometry, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = overlap
        pycolmap.match_sequential(db_path, matching_options=matching, pairing_options=pairing,
                                  verification_options=geometry, device=pycolmap.Device.cpu)
    seconds["match"] = time.perf_counter() - t

    summary = None
    t = time.perf_counter()
    if verification == "bclfilter":
        summary = verify_database(db_path, min_inliers=min_inliers, workers=workers,
                                  ray_address=ray_address, threshold=threshold, weights=weights,
                                  threads=threads, progress=progress)
    seconds["verify"] = time.perf_counter() - t

    t = time.perf_counter()
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = num_threads
    mapping.random_seed = seed
    mapping.min_num_matches = min_inliers
    recs = pycolmap.incremental_mapping(db_path, image_dir, sparse, options=mapping)
    seconds["map"] = time.perf_counter() - t
    return {"reconstructions": dict(recs), "database": db_path, "sparse": sparse,
            "verify": summary, "seconds": seconds}
