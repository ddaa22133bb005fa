"""bclfilter as the geometric verification of a COLMAP database.

    summary = verify_database("project/database.db")            # every matched pair
    summary = verify_database(db, pairs="pairs.txt", resume=True, workers=2)

Reads the cameras, keypoints and raw matches COLMAP's matcher wrote (``pycolmap.Database``),
runs bclfilter on every selected pair and writes the ``two_view_geometries`` rows COLMAP's
mapper reads (``config``, ``E``, ``F``, inlier matches), in place of COLMAP's own verification.

Intrinsics, per camera:

* ``camera.has_prior_focal_length`` (given by the user or read from EXIF): *calibrated*. The
  matched keypoints are undistorted with the camera model (``Camera.cam_from_img``) into the
  ideal pinhole frame of ``Camera.calibration_matrix()``, bclfilter estimates ``E``, and the
  row is ``CALIBRATED`` with ``E`` and ``F = K2^-T E K1^-1``.
* no prior focal length (COLMAP guessed ``1.2 * max(width, height)``): ``uncalibrated="approx"``
  (default) runs bclfilter with that guess as approximate intrinsics (the network sees
  coordinates off by the focal error; the inlier test is then an epipolar test under
  ``F``) and writes ``UNCALIBRATED`` with ``F`` only, as COLMAP does for such pairs;
  ``uncalibrated="fundamental"`` runs OpenCV's ``USAC_MAGSAC`` fundamental-matrix estimation on
  the pixels instead (no network). The summary counts these pairs and a warning says so.

Rows bclfilter writes are ``CALIBRATED``, ``UNCALIBRATED`` or, below ``min_inliers`` inliers,
``DEGENERATE`` with no inlier matches. It does not test for planar / panoramic scenes or
watermarks as COLMAP's verification does.

Resume: with ``resume=True`` a pair whose ``two_view_geometries`` row exists with a config other
than ``UNDEFINED`` is skipped; rows are committed one batch per transaction, so an interrupted
run leaves whole batches. Without it every selected pair is verified and its row replaced.

Workers: ``workers=0`` (default) verifies in this process with no Ray import; ``workers=N``
starts a local Ray instance with ``N`` CPUs, ``ray_address`` joins a cluster
(``bclfilter.colmap.distributed``). Either way this process is the database's only writer.
"""

from __future__ import annotations

import os
import time
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from bclfilter.colmap._deps import require_pycolmap
from bclfilter.colmap.worker import CLEAN_INLIER_RATIO, VerifyOptions, verify_batch

__all__ = ["verify_database", "read_pairs_file", "ColmapVerificationWarning"]


class ColmapVerificationWarning(UserWarning):
    """Something the caller should know about a verification run (e.g. uncalibrated pairs)."""


def read_pairs_file(path: str | os.PathLike) -> list[tuple[str, str]]:
    """Image-name pairs from a text file, one ``NAME1 NAME2`` per line (COLMAP's and hloc's
    pairs format; ``#`` comments and blank lines ignored). Returns ``[(name1, name2), ...]``."""
    out = []
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            if len(parts) != 2:
                raise ValueError(f"{path}:{lineno}: expected 'NAME1 NAME2', got {line!r}")
            out.append((parts[0], parts[1]))
    return out


class _Keypoints:
    """Undistorted keypoints per image, for the last ``maxsize`` images (an LRU cache)."""

    def __init__(self, db, cameras: dict, images: dict, maxsize: int = 512):
        self.db, self.cameras, self.images, self.maxsize = db, cameras, images, maxsize
        self.cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def __call__(self, image_id: int) -> np.ndarray:
        if image_id in self.cache:
            self.cache.move_to_end(image_id)
            return self.cache[image_id]
        cam = self.cameras[self.images[image_id].camera_id]
        xy = np.asarray(self.db.read_keypoints(image_id), np.float64)[:, :2]
        # COLMAP's own camera model undoes the distortion (any of its models)
        xn = np.asarray(cam.cam_from_img(np.ascontiguousarray(xy)), np.float64).reshape(-1, 2)
        K = cam.calibration_matrix()
        px = xn @ K[:2, :2].T + K[:2, 2]
        self.cache[image_id] = px
        if len(self.cache) > self.maxsize:
            self.cache.popitem(last=False)
        return px


def _select_pairs(pycolmap, db, images: dict, pairs) -> list[int]:
    """Pair ids to verify: every matched pair, or the given subset (each must have matches)."""
    pair_ids, counts = db.read_num_matches()
    matched = {int(p) for p, c in zip(pair_ids, counts) if c > 0}
    if pairs is None:
        return sorted(matched)
    if isinstance(pairs, (str, os.PathLike)):
        pairs = read_pairs_file(pairs)
    by_name = {im.name: iid for iid, im in images.items()}
    chosen, unknown, unmatched = [], [], []
    for item in pairs:
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise TypeError(f"pairs must be (name1, name2) tuples or a pairs file, got {item!r}")
        n1, n2 = item
        if n1 not in by_name or n2 not in by_name:
            unknown.append((n1, n2))
            continue
        pid = int(pycolmap.image_pair_to_pair_id(by_name[n1], by_name[n2]))
        (chosen if pid in matched else unmatched).append(pid if pid in matched else (n1, n2))
    if unknown:
        raise ValueError(f"{len(unknown)} pair(s) name images that are not in the database, "
                         f"e.g. {unknown[:3]}")
    if unmatched:
        raise ValueError(f"{len(unmatched)} pair(s) have no matches in the database (run the "
                         f"matcher on them first), e.g. {unmatched[:3]}")
    return list(dict.fromkeys(chosen))  # keep the file's order, drop repeats


def _payloads(pycolmap, db, pids: Sequence[int], images, cameras, kps: _Keypoints):
    """The worker payloads of ``pids`` and their raw matches ``(M, 2)`` (kept by the writer)."""
    payload, matches = [], {}
    for pid in pids:
        i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(pid))
        m = np.asarray(db.read_matches(i1, i2), np.uint32).reshape(-1, 2)
        c1, c2 = cameras[images[i1].camera_id], cameras[images[i2].camera_id]
        matches[pid] = m
        payload.append({"pair_id": pid, "points1": kps(i1)[m[:, 0]],
                        "points2": kps(i2)[m[:, 1]], "K1": c1.calibration_matrix(),
                        "K2": c2.calibration_matrix(),
                        "calibrated": bool(c1.has_prior_focal_length
                                           and c2.has_prior_focal_length)})
    return payload, matches


def _batches(pids: Sequence[int], size: int) -> Iterator[tuple[int, list[int]]]:
    for b, start in enumerate(range(0, len(pids), size)):
        yield b, list(pids[start:start + size])


def _two_view_geometry(pycolmap, r: dict, m: np.ndarray):
    g = pycolmap.TwoViewGeometry()
    g.config = getattr(pycolmap.TwoViewGeometryConfiguration, r["config"])
    if r["E"] is not None:
        g.E = np.asarray(r["E"], np.float64)
    if r["F"] is not None:
        g.F = np.asarray(r["F"], np.float64)
    g.inlier_matches = np.ascontiguousarray(m[r["inliers"]], np.uint32).reshape(-1, 2)
    return g


def verify_database(db_path: str | os.PathLike, min_inliers: int = 15,
                    pairs: str | os.PathLike | Iterable[tuple[str, str]] | None = None,
                    resume: bool = False, workers: int = 0, ray_address: str | None = None, *,
                    threshold: float = 1.0, prob: float = 0.9999, max_iters: int = 10000,
                    uncalibrated: str = "approx", weights=None, device=None,
                    threads: int | None = None, batch_pairs: int = 16, progress: bool = True,
                    clean_inlier_ratio: float | None = CLEAN_INLIER_RATIO,
                    _fault: dict | None = None) -> dict:
    """Verify the matched pairs of a COLMAP database with bclfilter; write two-view geometries.

    Args:
        db_path: a COLMAP database (``database.db``) with keypoints and matches.
        min_inliers: fewer inliers and the pair is written ``DEGENERATE`` (COLMAP's default 15).
        pairs: only these pairs: a pairs file (``NAME1 NAME2`` per line) or ``[(name1,
            name2), ...]``; each must have matches. Default: every matched pair.
        resume: skip pairs that already have a verified row (module docstring).
        workers: 0: this process (no Ray); ``N > 0``: a local Ray instance with ``N`` workers.
        ray_address: join this Ray cluster (``"auto"``, ``"ray://host:10001"``) instead.
        threshold: inlier threshold in pixels (squared Sampson distance <= threshold^2).
        prob, max_iters: of the robust estimator after the network.
        uncalibrated: ``"approx"`` or ``"fundamental"`` for cameras without a prior focal
            length (module docstring).
        weights, device: the ``BCLFilter``'s. threads: torch threads per worker (default: 1
            in Ray workers, unchanged in-process).
        batch_pairs: pairs per batch (a Ray task; pairs of equal ``M`` in it share a forward).
        progress: show a progress bar (``tqdm``, pairs/s) on stderr.
        clean_inlier_ratio: the clean-input shortcut (``PipelineConfig.clean_inlier_ratio``),
            by default ``worker.CLEAN_INLIER_RATIO`` (0.8), above the pipeline's 0.6: many of
            COLMAP's ratio-tested, cross-checked pairs take it, and at 0.8 the reconstructions
            kept their accuracy (``docs/sfm.md``); ``None`` runs the network on every pair.
        _fault: TESTING ONLY (``bclfilter.colmap.worker.VerifyOptions``).

    Returns:
        A dict: ``pairs`` (selected), ``skipped`` (resume), ``verified`` (rows written),
        ``calibrated`` / ``uncalibrated`` / ``degenerate`` (rows per config), ``fallbacks``,
        ``clean_shortcut`` (pairs PoseLib answered without the network),
        ``duplicates_dropped``, ``seconds``, ``pairs_per_s``, ``workers``, ``batches``.
    """
    pycolmap = require_pycolmap()
    db_path = Path(db_path)
    if not db_path.is_file():
        raise ValueError(f"db_path must be an existing COLMAP database file, got {db_path}")
    if not (isinstance(workers, (int, np.integer)) and workers >= 0):
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    if not (isinstance(batch_pairs, (int, np.integer)) and batch_pairs >= 1):
        raise ValueError(f"batch_pairs must be an integer >= 1, got {batch_pairs!r}")
    distributed = workers > 0 or ray_address is not None
    opts = VerifyOptions(threshold=threshold, prob=prob, max_iters=max_iters,
                         min_inliers=min_inliers, uncalibrated=uncalibrated, weights=weights,
                         device=device, threads=threads if threads or not distributed else 1,
                         clean_inlier_ratio=clean_inlier_ratio, fault=_fault)
    summary = {"pairs": 0, "skipped": 0, "verified": 0, "calibrated": 0, "uncalibrated": 0,
               "degenerate": 0, "fallbacks": 0, "clean_shortcut": 0, "duplicates_dropped": 0,
               "seconds": 0.0,
               "pairs_per_s": 0.0, "workers": int(workers) if not ray_address else ray_address,
               "batches": 0}
    db = pycolmap.Database.open(str(db_path))
    try:
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        images = {im.image_id: im for im in db.read_all_images()}
        pids = _select_pairs(pycolmap, db, images, pairs)
        summary["pairs"] = len(pids)
        if resume:
            undefined = int(pycolmap.TwoViewGeometryConfiguration.UNDEFINED)
            done_ids, geoms = db.read_two_view_geometries()
            done = {int(p) for p, g in zip(done_ids, geoms) if int(g.config) != undefined}
            pids = [p for p in pids if p not in done]
            summary["skipped"] = summary["pairs"] - len(pids)
        kps = _Keypoints(db, cameras, images)
        pending: dict[int, dict] = {}  # batch index -> raw matches of its pairs
        written: set[int] = set()

        def batches():
            for b, chunk in _batches(pids, batch_pairs):
                payload, matches = _payloads(pycolmap, db, chunk, images, cameras, kps)
                pending[b] = matches
                yield b, payload

        bar = _progress(len(pids), progress)
        t0 = time.perf_counter()

        def write(b: int, results: list[dict]) -> None:
            matches = pending.pop(b, None)
            if matches is None:  # a batch delivered twice: its rows are in already
                summary["duplicates_dropped"] += len(results)
                return
            with pycolmap.DatabaseTransaction(db):
                for r in results:
                    pid = int(r["pair_id"])
                    if pid in written:
                        summary["duplicates_dropped"] += 1
                        continue
                    i1, i2 = (int(v) for v in pycolmap.pair_id_to_image_pair(pid))
                    g = _two_view_geometry(pycolmap, r, matches[pid])
                    if db.exists_two_view_geometry(i1, i2):
                        db.update_two_view_geometry(i1, i2, g)
                    else:
                        db.write_two_view_geometry(i1, i2, g)
                    written.add(pid)
                    summary["verified"] += 1
                    summary[r["config"].lower()] += 1
                    summary["fallbacks"] += bool(r["note"] and "fallback" in r["note"])
                    summary["clean_shortcut"] += bool(r.get("clean"))
            summary["batches"] += 1
            if bar is not None:
                bar.update(len(results))

        if not distributed:
            for b, payload in batches():
                write(b, verify_batch(payload, opts, b))
        else:
            from bclfilter.colmap.distributed import run_batches

            run_batches(batches(), opts, write, workers=workers, address=ray_address)
        if bar is not None:
            bar.close()
        summary["seconds"] = time.perf_counter() - t0
        summary["pairs_per_s"] = summary["verified"] / max(summary["seconds"], 1e-9)
    finally:
        db.close()
    if summary["uncalibrated"]:
        how = ("bclfilter with COLMAP's focal-length guess" if uncalibrated == "approx"
               else "cv2 USAC_MAGSAC fundamental matrices")
        warnings.warn(f"bclfilter.colmap: {summary['uncalibrated']} pair(s) involve cameras "
                      f"without a prior focal length; verified with {how} and written as "
                      f"UNCALIBRATED (set camera parameters for essential matrices)",
                      ColmapVerificationWarning, stacklevel=2)
    return summary


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="pairs", desc="bclfilter verify", dynamic_ncols=True)
