"""Small COLMAP databases built from the shipped Strecha mini images, for tests/colmap/."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

STRECHA = Path(__file__).resolve().parents[2] / "bclfilter" / "assets" / "strecha"


def pinhole_params(scene: str) -> str:
    """COLMAP PINHOLE parameters of a shipped scene (its K, shifted to COLMAP's +0.5 px)."""
    cams = json.loads((STRECHA / scene / "cameras.json").read_text())["cameras"]
    K = np.asarray(next(iter(cams.values()))["K"])
    return f"{K[0, 0]},{K[1, 1]},{K[0, 2] + 0.5},{K[1, 2] + 0.5}"


def build_database(tmp: Path, scene: str = "fountain-P11", names=("0000.jpg", "0001.jpg",
                   "0002.jpg", "0003.jpg"), calibrated: bool = True,
                   max_features: int = 1024) -> tuple[Path, Path]:
    """A database with SIFT keypoints and raw (unverified) matches of ``names``.

    Returns ``(database path, image folder)``."""
    import pycolmap

    images = tmp / "images"
    images.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copy(STRECHA / scene / n, images / n)
    db = tmp / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    if calibrated:
        reader.camera_params = pinhole_params(scene)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    extraction.sift.max_num_features = max_features
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 1
    matching.skip_geometric_verification = True
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    return db, images


def read_rows(db_path: Path) -> dict:
    """``{(id1, id2): TwoViewGeometry}`` as COLMAP reads them back."""
    import pycolmap

    with pycolmap.Database.open(str(db_path)) as db:
        ids, geoms = db.read_two_view_geometries()
        return {tuple(int(v) for v in pycolmap.pair_id_to_image_pair(p)): g
                for p, g in zip(ids, geoms)}


def raw_matches(db_path: Path) -> dict:
    import pycolmap

    with pycolmap.Database.open(str(db_path)) as db:
        ids, ms = db.read_all_matches()
        return {tuple(int(v) for v in pycolmap.pair_id_to_image_pair(p)): np.asarray(m)
                for p, m in zip(ids, ms)}
