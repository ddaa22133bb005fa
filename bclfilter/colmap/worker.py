"""Verification of one batch of image pairs: what an in-process loop or a Ray worker runs.

Nothing here touches the database or imports ``pycolmap``: the driver (``bclfilter.colmap.
verify``) reads the pairs, sends batches of plain numpy payloads, and writes what comes back.

A payload is a dict per pair::

    {"pair_id": int, "points1": (M, 2) float64, "points2": (M, 2) float64,
     "K1": (3, 3), "K2": (3, 3), "calibrated": bool}

with ``points*`` the matched keypoints already undistorted into the ideal pinhole frame of
``K*`` (pixels). A result is a dict per pair::

    {"pair_id": int, "config": "CALIBRATED" | "UNCALIBRATED" | "DEGENERATE",
     "E": (3, 3) or None, "F": (3, 3) or None, "inliers": (M,) bool, "note": str or None}
"""

from __future__ import annotations

import os
import warnings
from typing import Sequence

import numpy as np

from bclfilter.pipeline.config import PipelineConfig

__all__ = ["VerifyOptions", "verify_batch", "fundamental_from_essential"]

#: The clean-input shortcut's inlier ratio in SfM verification, above the pipeline's 0.6:
#: at 0.8 the Strecha reconstructions kept their accuracy (docs/sfm.md, "Throughput").
CLEAN_INLIER_RATIO = 0.8

#: Fewest matches the estimators accept at all (the five-point minimum).
MIN_POINTS = 5

# One filter per process: a Ray worker process runs many batches and loads the model once.
_FILTERS: dict = {}


def VerifyOptions(*, threshold: float = 1.0, prob: float = 0.9999, max_iters: int = 10000,
                  min_inliers: int = 15, uncalibrated: str = "approx", weights=None,
                  device=None, threads: int | None = None, batch_size: int = 16,
                  clean_inlier_ratio: float | None = CLEAN_INLIER_RATIO,
                  fault: dict | None = None) -> dict:
    """The options every batch is verified with, as a plain (picklable) dict.

    Args:
        threshold: inlier threshold in pixels (squared Sampson distance, as OpenCV).
        prob, max_iters: of the robust estimator after the network.
        min_inliers: fewer inliers than this and the pair is written as ``DEGENERATE``.
        uncalibrated: for cameras without a prior focal length: ``"approx"`` (bclfilter with
            the camera's current parameters as approximate intrinsics, written as
            ``UNCALIBRATED`` with ``F`` only) or ``"fundamental"`` (``cv2.findFundamentalMat``
            with ``USAC_MAGSAC`` on the pixels, no network).
        weights, device: of the ``BCLFilter`` (default: shipped weights, CPU).
        threads: ``torch.set_num_threads`` in the process that verifies (``None``: unchanged).
        batch_size: most pairs per network forward (pairs of equal ``M`` share one).
        clean_inlier_ratio: the pipeline's clean-input shortcut (``PipelineConfig``; ``None``:
            the network verifies every pair).
        fault: TESTING ONLY: ``{"batch": i, "marker": path}`` makes the process verifying
            batch ``i`` exit abruptly the first time (when ``marker`` does not exist yet).
    """
    if uncalibrated not in ("approx", "fundamental"):
        raise ValueError(f"uncalibrated must be 'approx' or 'fundamental', got {uncalibrated!r}")
    if not (isinstance(min_inliers, (int, np.integer)) and min_inliers >= MIN_POINTS):
        raise ValueError(f"min_inliers must be an integer >= {MIN_POINTS}, got {min_inliers!r}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive number of pixels, got {threshold!r}")
    return {"threshold": float(threshold), "prob": float(prob), "max_iters": int(max_iters),
            "min_inliers": int(min_inliers), "uncalibrated": uncalibrated,
            "weights": None if weights is None else str(weights), "device": device,
            "threads": threads, "batch_size": int(batch_size),
            "clean_inlier_ratio": PipelineConfig(clean_inlier_ratio=clean_inlier_ratio)
            .clean_inlier_ratio, "fault": fault}


def _filter(opts: dict):
    clean = opts["clean_inlier_ratio"]
    key = (opts["weights"], opts["device"], opts["batch_size"], clean)
    if key not in _FILTERS:
        from bclfilter.api.core import BCLFilter

        _FILTERS[key] = BCLFilter(weights=opts["weights"], device=opts["device"],
                                  batch_size=opts["batch_size"],
                                  config=PipelineConfig(clean_inlier_ratio=clean))
    return _FILTERS[key]


def fundamental_from_essential(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """``F = K2^-T E K1^-1`` (``(3, 3)`` each), scaled to unit Frobenius norm."""
    F = np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)
    return F / np.linalg.norm(F)


def _degenerate(pid: int, m: int, note: str) -> dict:
    return {"pair_id": pid, "config": "DEGENERATE", "E": None, "F": None,
            "inliers": np.zeros(m, bool), "note": note}


def _fundamental(p: dict, opts: dict) -> dict:
    import cv2

    # OpenCV's USAC_MAGSAC on pixels: no network exists for unknown intrinsics.
    F, mask = cv2.findFundamentalMat(p["points1"], p["points2"], cv2.USAC_MAGSAC,
                                     opts["threshold"], opts["prob"], opts["max_iters"])
    m = len(p["points1"])
    if F is None or F.shape != (3, 3) or mask is None:
        return _degenerate(p["pair_id"], m, "cv2.findFundamentalMat found no model")
    return {"pair_id": p["pair_id"], "config": "UNCALIBRATED", "E": None,
            "F": F / np.linalg.norm(F), "inliers": mask.reshape(-1).astype(bool),
            "note": "uncalibrated: cv2 USAC_MAGSAC fundamental matrix"}


def _maybe_fault(opts: dict, batch_index: int) -> None:
    fault = opts.get("fault")
    if fault and fault.get("batch") == batch_index and not os.path.exists(fault["marker"]):
        with open(fault["marker"], "w") as fh:
            fh.write(f"killed pid {os.getpid()} on batch {batch_index}\n")
        os._exit(17)  # an abrupt death (no exception, no cleanup), as an OOM kill would be


def verify_batch(payload: Sequence[dict], opts: dict, batch_index: int = -1) -> list[dict]:
    """Verify a batch of pairs (module docstring for the dicts); one result per pair, in order.

    The pairs that go through the network are verified by one ``find_essential_batch`` call,
    so pairs with equal ``M`` share a forward. Below ``min_inliers`` (or no model found) a pair
    is ``DEGENERATE`` with no inliers, as COLMAP writes its failed pairs.
    """
    _maybe_fault(opts, batch_index)
    if opts.get("threads"):
        import torch

        previous = torch.get_num_threads()
        torch.set_num_threads(int(opts["threads"]))
        try:
            return _verify_batch(payload, opts)
        finally:  # in-process, the caller's setting stays as it was
            torch.set_num_threads(previous)
    return _verify_batch(payload, opts)


def _verify_batch(payload: Sequence[dict], opts: dict) -> list[dict]:
    results: list[dict | None] = [None] * len(payload)
    net_idx = []
    for i, p in enumerate(payload):
        m = len(p["points1"])
        if m < max(MIN_POINTS, opts["min_inliers"]):
            results[i] = _degenerate(p["pair_id"], m, f"{m} matches < min_inliers "
                                                      f"{opts['min_inliers']}")
        elif not p["calibrated"] and opts["uncalibrated"] == "fundamental":
            results[i] = _fundamental(p, opts)
        else:
            net_idx.append(i)
    if net_idx:
        from bclfilter.api.core import BCLFilterWarning

        filt = _filter(opts)
        with warnings.catch_warnings():
            # fallbacks are reported per pair in "note" (and counted by the driver)
            warnings.simplefilter("ignore", BCLFilterWarning)
            out = filt.find_essential_batch(
                [(payload[i]["points1"], payload[i]["points2"], payload[i]["K1"],
                  payload[i]["K2"]) for i in net_idx],
                threshold=opts["threshold"], prob=opts["prob"], maxIters=opts["max_iters"],
                return_info=True)
        for i, (E, mask, info) in zip(net_idx, out):
            p = payload[i]
            note = f"fallback: {info['fallback']}" if info.get("fallback") else None
            if E is None:
                results[i] = _degenerate(p["pair_id"], len(mask), note or "no essential matrix")
                continue
            E = E[:3]  # one solution (the API returns the best first)
            calibrated = bool(p["calibrated"])
            sel = info.get("selection") or {}
            results[i] = {"pair_id": p["pair_id"],
                          "config": "CALIBRATED" if calibrated else "UNCALIBRATED",
                          "E": E if calibrated else None,
                          "F": fundamental_from_essential(E, p["K1"], p["K2"]),
                          "inliers": mask.reshape(-1).astype(bool),
                          "clean": str(sel.get("reason", "")).startswith("clean input"),
                          "note": note if calibrated else
                          "uncalibrated: bclfilter with the camera's approximate intrinsics"
                          + (f"; {note}" if note else "")}
    for r in results:
        if r["config"] != "DEGENERATE" and int(r["inliers"].sum()) < opts["min_inliers"]:
            r.update(config="DEGENERATE", E=None, F=None,
                     note=f"{int(r['inliers'].sum())} inliers < min_inliers "
                          f"{opts['min_inliers']}", inliers=np.zeros_like(r["inliers"]))
    return results
