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

``verification="auto"`` (the default) is ``"bclfilter"`` when every camera has a prior focal
length (given or from EXIF), and ``"two-pass"`` otherwise: without intrinsics BCLNet would
see coordinates skewed by COLMAP's guesses (focal ``1.2 * max(w, h)``, often 20-40 % off;
principal point at the image centre, a few pixels off), so they are estimated first
(``docs/sfm.md`` has the measurements); ``result["note"]`` says which ran.

``verification="two-pass"``: COLMAP verifies every pair. Each camera's focal length is then
pooled from the raw matches by Bougnoux's formula (``bclfilter.colmap.intrinsics``), only as
a test: where the pairs disagree the views' geometry is too weak to self-calibrate, and the
camera keeps COLMAP's guess and rows. COLMAP's mapping runs (``OUT/pass1/``) with its bundle
adjustment estimating focal length, distortion and principal point; a camera that passed the
test, is registered in at least ``AutoConfig.min_images`` images and has plausible
parameters gets them as its prior in the database, bclfilter verifies every pair of two such
cameras again (a pair it rejects that COLMAP had accepted keeps COLMAP's row), and the mapper
runs a second time. ``result["intrinsics"]`` (and ``OUT/intrinsics.json``) says, camera by
camera, which happened and why. Where no camera passes, the first mapping is skipped and the
result is COLMAP's own.

``verification="bougnoux"`` needs no first mapping: COLMAP verifies every pair, then each
camera's focal length is pooled from the raw matches' fundamental matrices
(``bclfilter.colmap.intrinsics``); a camera whose estimate is trusted gets it as its prior,
bclfilter verifies the pairs of two such cameras again, and the mapper runs once. An
untrusted camera keeps COLMAP's guess and rows (``result["intrinsics"]`` says why).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bclfilter.colmap._deps import require_pycolmap
from bclfilter.colmap.intrinsics import FocalConfig, estimate_focals
from bclfilter.colmap.verify import verify_database
from bclfilter.colmap.worker import CLEAN_INLIER_RATIO

__all__ = ["AutoConfig", "MATCHERS", "VERIFICATIONS", "reconstruct"]

MATCHERS = ("exhaustive", "sequential")
VERIFICATIONS = ("auto", "bclfilter", "two-pass", "bougnoux", "colmap")


@dataclass(frozen=True)
class AutoConfig:
    """When ``verification="two-pass"`` trusts the intrinsics of its first (COLMAP) pass.

    A camera's bundle-adjusted parameters become its prior when it is registered in at least
    ``min_images`` images of the first pass's largest model and its focal length lies within
    ``[min_focal_ratio, max_focal_ratio] * max(width, height)`` with distortion parameters
    at most ``max_extra_param`` (``pycolmap.Camera.has_bogus_params``, as COLMAP's mapper).
    """

    min_images: int = 3
    min_focal_ratio: float = 0.1
    max_focal_ratio: float = 10.0
    max_extra_param: float = 1.0
    #: A pair that COLMAP's first-pass verification accepted and bclfilter's leaves
    #: DEGENERATE keeps COLMAP's row: wide-baseline pairs with few inliers tie the model
    #: together, and losing them costs more than their outliers do.
    keep_colmap_pairs: bool = True
    #: The second mapping refines the adopted intrinsics again in its bundle adjustments
    #: (``False``: they stay fixed at the first pass's values).
    refine_intrinsics: bool = True
    #: The first pass's bundle adjustments also estimate the principal point (COLMAP keeps
    #: it at the image centre by default), which bclfilter's essential matrices depend on:
    #: at a principal point 5-6 px off they keep a biased 1 px inlier set (docs/sfm.md).
    refine_principal_point: bool = True
    #: A first-pass principal point further than this share of the image side from the
    #: centre is not trusted.
    max_principal_offset: float = 0.1


def reconstruct(image_dir: str | os.PathLike, out_dir: str | os.PathLike, *,
                camera_model: str = "SIMPLE_RADIAL", camera_params: str | None = None,
                single_camera: bool = False, matcher: str = "exhaustive",
                verification: str = "auto", max_image_size: int = 3200,
                max_num_features: int = 8192, overlap: int = 10, min_inliers: int = 15,
                threshold: float = 1.0, workers: int = 0, ray_address: str | None = None,
                weights=None, threads: int | None = None, num_threads: int = -1,
                seed: int = 0, overwrite: bool = False, progress: bool = True,
                auto: AutoConfig = AutoConfig(), focal: FocalConfig = FocalConfig(),
                clean_inlier_ratio: float | None = CLEAN_INLIER_RATIO,
                refine_principal_point: bool = False) -> dict:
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
        verification: ``"auto"`` (module docstring), ``"bclfilter"`` (one pass; uncalibrated
            cameras with COLMAP's focal guess), ``"two-pass"``, ``"bougnoux"`` (module
            docstring) or ``"colmap"`` (COLMAP's own, for comparison).
        max_image_size, max_num_features: SIFT extraction.
        min_inliers, threshold, workers, ray_address, weights, threads, clean_inlier_ratio:
            of ``verify_database``.
        num_threads: COLMAP's threads (-1: all). seed: COLMAP's random seed.
        progress: progress bar of the verification.
        auto: the trust test of ``verification="two-pass"``'s first-pass intrinsics.
        focal: the trust test of ``verification="bougnoux"``'s pooled focal lengths.
        refine_principal_point: the final mapping's bundle adjustments also estimate the
            principal point (COLMAP's ``ba_refine_principal_point``; off in COLMAP).

    Returns:
        ``{"reconstructions": {k: pycolmap.Reconstruction}, "database": Path, "sparse": Path,
        "verify": summary or None, "verification": what ran (``"bclfilter"``, ``"colmap"`` or
        ``"two-pass"``), "intrinsics": per camera id ``{"source", "reason", "params",
        "registered_images"}`` for ``"two-pass"`` (``{"source", "reason", "focal", "estimates",
        "spread"}`` for ``"bougnoux"``; else ``None``), "note": why ``"auto"`` chose
        what it did (else ``None``),
        "seconds": {"extract", "match", "verify", "map"}`` (two-pass: also ``"pass1_map"``)}``.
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

    with pycolmap.Database.open(str(db_path)) as db:
        cams = db.read_all_cameras()
        calibrated = all(c.has_prior_focal_length for c in cams)
        calibrated_ids = {int(c.camera_id) for c in cams if c.has_prior_focal_length}
        n_cameras = len(cams)
    ran, note = verification, None
    if verification == "auto":
        ran = "bclfilter" if calibrated else "two-pass"
        note = ("every camera has a prior focal length: bclfilter's verification" if calibrated
                else "a camera has no prior focal length: two-pass (COLMAP's verification and "
                     "mapping estimate the intrinsics where the pairs' focal lengths agree, "
                     "then bclfilter verifies with them)")

    t = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    matching.skip_geometric_verification = ran == "bclfilter"   # bougnoux: COLMAP's rows first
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

    def mapping_pass(into: Path, refine_intrinsics: bool = True,
                     refine_principal_point: bool = False) -> dict:
        mapping = pycolmap.IncrementalPipelineOptions()
        mapping.num_threads = num_threads
        mapping.random_seed = seed
        mapping.min_num_matches = min_inliers
        mapping.ba_refine_principal_point = refine_principal_point
        if not refine_intrinsics:
            mapping.ba_refine_focal_length = False
            mapping.ba_refine_principal_point = False
            mapping.ba_refine_extra_params = False
        return dict(pycolmap.incremental_mapping(db_path, image_dir, into, options=mapping))

    verify = dict(min_inliers=min_inliers, workers=workers, ray_address=ray_address,
                  threshold=threshold, weights=weights, threads=threads, progress=progress,
                  clean_inlier_ratio=clean_inlier_ratio)
    summary, intrinsics = None, None
    t = time.perf_counter()
    if ran == "bclfilter":
        summary = verify_database(db_path, **verify)
    elif ran == "two-pass":
        # self-calibration is as weak as the pairs' geometry: where Bougnoux's focal lengths
        # scatter (near-degenerate motion), the principal point does not come out either
        with pycolmap.Database.open(str(db_path)) as db:
            refuse = {c: e for c, e in estimate_focals(db, focal).items()
                      if not (e["trusted"] or c in calibrated_ids)}
        seconds["estimate"] = time.perf_counter() - t
        first = {}
        if len(refuse) < n_cameras:
            pass1 = out_dir / "pass1"
            shutil.rmtree(pass1, ignore_errors=True)
            pass1.mkdir()
            t1 = time.perf_counter()
            first = mapping_pass(pass1, refine_principal_point=auto.refine_principal_point)
            seconds["pass1_map"] = time.perf_counter() - t1
        intrinsics = _adopt_intrinsics(pycolmap, db_path, first, auto, refused={
            c: f"self-calibration refused: {e['reason']}" for c, e in refuse.items()})
        if note is not None and not any(v["source"] == "pass1" for v in intrinsics.values()):
            note += "; no camera passed, so COLMAP's own verification stands"
        (out_dir / "intrinsics.json").write_text(json.dumps(
            {str(k): v for k, v in intrinsics.items()}, indent=1))
        pairs = _pairs_of_cameras(pycolmap, db_path, {c for c, v in intrinsics.items()
                                                      if v["source"] == "pass1"})
        t = time.perf_counter()
        if pairs:
            with pycolmap.Database.open(str(db_path)) as db:
                first_rows = dict(zip(*db.read_two_view_geometries()))
            summary = verify_database(db_path, pairs=pairs, **verify)
            if auto.keep_colmap_pairs:
                summary["kept_colmap"] = _keep_colmap_pairs(pycolmap, db_path, first_rows,
                                                            min_inliers)
    elif ran == "bougnoux":
        with pycolmap.Database.open(str(db_path)) as db:
            intrinsics = _adopt_focals(db, estimate_focals(db, focal))
        (out_dir / "intrinsics.json").write_text(json.dumps(
            {str(k): v for k, v in intrinsics.items()}, indent=1))
        seconds["estimate"] = time.perf_counter() - t
        pairs = _pairs_of_cameras(pycolmap, db_path, {c for c, v in intrinsics.items()
                                                      if v["source"] == "bougnoux"})
        t = time.perf_counter()
        if pairs:
            summary = verify_database(db_path, pairs=pairs, **verify)
    seconds["verify"] = time.perf_counter() - t

    t = time.perf_counter()
    recs = mapping_pass(sparse, refine_intrinsics=ran != "two-pass" or auto.refine_intrinsics,
                        refine_principal_point=refine_principal_point)
    seconds["map"] = time.perf_counter() - t
    return {"reconstructions": recs, "database": db_path, "sparse": sparse,
            "verify": summary, "verification": ran, "intrinsics": intrinsics, "note": note,
            "seconds": seconds}


def _adopt_intrinsics(pycolmap, db_path: Path, models: dict, auto: AutoConfig,
                      refused: dict | None = None) -> dict:
    """Per camera of the database: adopt the first pass's bundle-adjusted parameters as its
    prior (``has_prior_focal_length``) where ``auto`` trusts them; say why not elsewhere.
    ``refused``: camera id -> reason, cameras that keep their parameters whatever the pass."""
    best = max(models.values(), key=lambda r: r.num_reg_images(), default=None)
    refused = refused or {}
    out = {}
    with pycolmap.Database.open(str(db_path)) as db:
        for cam in db.read_all_cameras():
            cid = int(cam.camera_id)
            seen = 0 if best is None else sum(
                1 for im in best.images.values() if im.camera_id == cid and im.has_pose)
            entry = {"source": "colmap", "registered_images": seen, "model": cam.model.name,
                     "params": [float(v) for v in cam.params], "guess": True}
            pp_off = None
            if best is not None and cid in best.cameras:
                est = best.cameras[cid]
                pp = [est.params[i] for i in est.principal_point_idxs()]
                pp_off = max(abs(pp[0] - cam.width / 2) / cam.width,
                             abs(pp[1] - cam.height / 2) / cam.height)
            if cid in refused:
                entry["reason"] = refused[cid]
            elif seen < auto.min_images:
                entry["reason"] = (f"registered in {seen} image(s) of the first pass's largest "
                                   f"model (fewer than {auto.min_images})")
            else:
                est = best.cameras[cid]
                if est.has_bogus_params(auto.min_focal_ratio, auto.max_focal_ratio,
                                        auto.max_extra_param):
                    entry["reason"] = (f"implausible first-pass parameters "
                                       f"{[round(float(v), 4) for v in est.params]}")
                elif pp_off is not None and pp_off > auto.max_principal_offset:
                    entry["reason"] = (f"first-pass principal point {pp_off:.1%} of the image "
                                       f"from its centre (more than "
                                       f"{auto.max_principal_offset:.0%})")
                else:
                    cam.params = est.params
                    cam.has_prior_focal_length = True
                    db.update_camera(cam)
                    entry.update(source="pass1", guess=False,
                                 params=[float(v) for v in est.params],
                                 reason=f"bundle adjustment of {seen} registered images")
            out[cid] = entry
    return out


def _adopt_focals(db, estimates: dict) -> dict:
    """Write each trusted pooled focal length into its camera as the prior; returns, per
    camera, where its intrinsics came from and why."""
    out = {}
    for cam in db.read_all_cameras():
        cid = int(cam.camera_id)
        est = estimates[cid]
        entry = {"source": "colmap", "focal": est["focal"], "estimates": est["estimates"],
                 "spread": est["spread"], "reason": est["reason"]}
        if est["trusted"]:
            params = np.asarray(cam.params, np.float64)
            for i in cam.focal_length_idxs():
                params[i] = est["focal"]
            cam.params = params
            cam.has_prior_focal_length = True
            db.update_camera(cam)
            entry["source"] = "bougnoux"
        entry["params"] = [float(v) for v in cam.params]
        out[cid] = entry
    return out


def _keep_colmap_pairs(pycolmap, db_path: Path, first_rows: dict, min_inliers: int) -> int:
    """Write COLMAP's first-pass row back for each pair bclfilter made DEGENERATE and COLMAP
    had accepted with at least ``min_inliers`` inliers; returns how many."""
    degenerate = pycolmap.TwoViewGeometryConfiguration.DEGENERATE
    kept = 0
    with pycolmap.Database.open(str(db_path)) as db:
        # (read_two_view_geometries leaves out rows without inlier matches: read pair by pair)
        for pid, old in first_rows.items():
            if old.config == degenerate or len(old.inlier_matches) < min_inliers:
                continue
            i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(int(pid)))
            if db.read_two_view_geometry(i1, i2).config == degenerate:
                db.update_two_view_geometry(i1, i2, old)
                kept += 1
    return kept


def _pairs_of_cameras(pycolmap, db_path: Path, cameras: set) -> list[tuple[str, str]]:
    """The matched image pairs (by name) whose two images both have a camera in ``cameras``."""
    with pycolmap.Database.open(str(db_path)) as db:
        images = {im.image_id: im for im in db.read_all_images()}
        pair_ids, counts = db.read_num_matches()
    out = []
    for pid, c in zip(pair_ids, counts):
        i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(int(pid)))
        if c > 0 and images[i1].camera_id in cameras and images[i2].camera_id in cameras:
            out.append((images[i1].name, images[i2].name))
    return out
