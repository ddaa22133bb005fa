"""The BCLNet pipeline on normalised coordinates: network, optional refinement, verification.

This is the core behind ``bclfilter.find_essential_bcl``; it takes correspondences already
normalised by the intrinsics (``K^-1 [u v 1]``) and a threshold in the same units, and checks
nothing but shapes (the public API in ``bclfilter.api`` checks its inputs).

    res = estimate_normalized(model, x1n, x2n, threshold=1.0 / f)   # f: mean focal (px)
    res.E              # (3, 3) float64, or None
    res.inliers        # (N,) bool
    res.probabilities  # (N,) float in [0, 1]

Rules (the same in every path, so the mask always agrees with the returned E):

* **Threshold.** ``threshold`` is OpenCV's pixel threshold divided by the focal length, as
  ``cv2.findEssentialMat`` does internally. A correspondence is an inlier of ``E`` iff its
  squared Sampson distance (normalised coordinates) is ``<= threshold ** 2``: the test OpenCV's
  essential-matrix RANSAC applies to its own model. The final ``inliers`` are this test over ALL
  ``N`` input points, whichever path produced ``E``.
* **Network only** (``refine=None``, the paper's path): ``E`` is the network's weighted
  eight-point ``E_hat`` projected onto the essential manifold (singular values ``(1, 1, 0)``,
  unit Frobenius norm), so ``cv2.recoverPose`` and ``cv2.decomposeEssentialMat`` accept it.
* **Refinement** (``refine="USAC_MAGSAC"`` etc., any name of ``bclfilter.estimators.BACKENDS``
  or an object with the backend interface): the network prunes, then the robust estimator
  runs on the candidates; by default (``candidates="auto"``) on the ``N/4`` points the network
  kept for its eight-point (``"kept"``), while ``USAC_PROSAC`` samples ALL points in order of
  decreasing probability. The paper's RANSAC post-processing, the points BCLNet's own
  verification accepts (``probabilities > 0.5``: symmetric epipolar distance under ``E_hat``
  below ``1e-4``), is ``candidates="verified"``. Measured with
  ``examples/compare_baselines.py --pairs 40 --n 1000 --max-iters 2000 --seed 7`` on an EARLY
  training checkpoint (step 100): mAP5 0.575 (kept), 0.450 (verified), 0.500 (union of the
  two), 0.600 (PROSAC, all points ordered), against 0.525 for USAC_MAGSAC alone; the kept set
  does not depend on ``E_hat`` being right. Re-measure with trained weights.
* **Fallback.** USAC_MAGSAC on all points when the network cannot run (no model, ``N`` below
  ``model.config.min_correspondences``) or its result is degenerate (``E`` missing or
  non-finite, or fewer than ``MIN_INLIERS`` verified inliers). ``fallback`` says why; it is
  ``None`` when the requested path produced the result.

When the network did not run, ``probabilities`` is the 0/1 fallback mask and ``kept`` is empty.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence, Union

import numpy as np
import torch

from .estimators import EssentialBackend, OpenCVBackend, get_backend
from .geometry import sampson_distance
from .model import BCLNet

__all__ = ["CANDIDATES", "FALLBACK_BACKEND", "MIN_CANDIDATES", "MIN_INLIERS", "PipelineResult",
           "PixelFrameBackend",
           "essential_projection", "estimate_normalized", "estimate_normalized_batch",
           "verify"]

#: Fewest verified inliers an estimate needs before it is accepted (the five-point minimum).
MIN_INLIERS = 5
#: Fewest candidates handed to a refinement backend before the network's kept set is used.
MIN_CANDIDATES = 16
#: The choices of which points a refinement backend sees (see ``estimate_normalized``).
CANDIDATES = ("auto", "kept", "verified", "union", "all")
#: The estimator every fallback uses, on all points.
FALLBACK_BACKEND = "USAC_MAGSAC"

Refine = Union[str, EssentialBackend, None]


@dataclass
class PipelineResult:
    """The outcome for one pair of ``N`` correspondences.

    Attributes:
        E: ``(3, 3)`` float64 essential matrix (``x2^T E x1 = 0``, unit Frobenius norm), or
            ``None`` when even the fallback found none.
        inliers: ``(N,)`` bool, Sampson distance under ``E`` ``<= threshold ** 2``.
        probabilities: ``(N,)`` float64 in ``[0, 1]``, BCLNet's full-size verification score
            ``th / (th + residual)`` (0.5 at its own threshold ``1e-4``); the 0/1 ``inliers``
            when the network did not run.
        kept: ``(M,)`` int64 indices of the ``M = N/4`` points the network kept for its
            eight-point (best first); empty when the network did not run.
        candidates: ``(C,)`` int64 indices handed to the refinement backend (all ``N`` for
            PROSAC and the fallback, empty for the network-only path).
        backend: what produced ``E``: ``"BCLNET"``, ``"BCLNET+<backend>"``, or the fallback's
            backend name.
        fallback: why the fallback ran, or ``None``.
        timings: milliseconds per stage: ``network``, ``refine``, ``verify``, ``total``.
    """

    E: np.ndarray | None
    inliers: np.ndarray
    probabilities: np.ndarray
    kept: np.ndarray
    candidates: np.ndarray
    backend: str
    fallback: str | None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def essential_projection(E: np.ndarray) -> np.ndarray:
    """Nearest essential matrix in Frobenius norm: singular values ``(1, 1, 0)``.

    Args:
        E: ``(3, 3)`` any matrix (e.g. an eight-point estimate).
    Returns:
        ``(3, 3)`` float64 with singular values ``(s, s, 0)``, unit Frobenius norm.
    """
    U, _, Vt = np.linalg.svd(np.asarray(E, dtype=np.float64))
    return (U @ np.diag([1.0, 1.0, 0.0]) @ Vt) / np.sqrt(2.0)


def verify(E: np.ndarray, x1n: np.ndarray, x2n: np.ndarray, threshold: float) -> np.ndarray:
    """OpenCV's inlier test for an essential matrix, over all points.

    Args:
        E: ``(3, 3)``. x1n, x2n: ``(N, 2)`` normalised points. threshold: normalised units.
    Returns:
        ``(N,)`` bool: squared Sampson distance ``<= threshold ** 2``.
    """
    x = torch.from_numpy(np.concatenate([x1n, x2n], axis=1).astype(np.float64))[None]
    d = sampson_distance(x, torch.from_numpy(np.asarray(E, dtype=np.float64))[None])[0]
    return (d <= float(threshold) ** 2).numpy()


class PixelFrameBackend(OpenCVBackend):
    """An OpenCV estimator run in the pixel-scaled frame of the normalised points (focal
    required); see :class:`bclfilter.estimators.OpenCVBackend` for why."""

    def __init__(self, method: str, focal: float):
        super().__init__(method, focal=focal)


def _backend(refine: Refine, focal: float | None = None) -> EssentialBackend | None:
    """The refinement backend; OpenCV methods run in the pixel frame when ``focal`` is known."""
    if refine is None or hasattr(refine, "estimate"):
        return refine
    return get_backend(refine, focal=focal)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def _accepted(E: np.ndarray | None, inliers: np.ndarray) -> str | None:
    """Why an estimate is degenerate, or None if it is usable."""
    if E is None:
        return "no essential matrix"
    if not np.all(np.isfinite(E)):
        return "non-finite essential matrix"
    if inliers.sum() < MIN_INLIERS:
        return f"only {int(inliers.sum())} verified inliers (< {MIN_INLIERS})"
    return None


def _fallback(x1n, x2n, threshold, reason, *, prob, max_iters, focal=None, probabilities=None,
              kept=None, timings=None) -> PipelineResult:
    timings = dict(timings or {})
    t0 = time.perf_counter()
    est = _backend(FALLBACK_BACKEND, focal).estimate(x1n, x2n, threshold, prob=prob,
                                                     max_iters=max_iters)
    timings["refine"] = timings.get("refine", 0.0) + _ms(t0)
    t0 = time.perf_counter()
    n = len(x1n)
    E = est.E if est.ok else None
    inliers = verify(E, x1n, x2n, threshold) if E is not None else np.zeros(n, bool)
    timings["verify"] = timings.get("verify", 0.0) + _ms(t0)
    if E is not None and _accepted(E, inliers) is not None:
        reason = f"{reason}; the fallback found {_accepted(E, inliers)}"
    elif E is None:
        reason = f"{reason}; the fallback failed too ({est.error})"
    if probabilities is None:
        probabilities = inliers.astype(np.float64)
    return PipelineResult(E, inliers, probabilities,
                          kept if kept is not None else np.zeros(0, np.int64),
                          np.arange(n, dtype=np.int64), FALLBACK_BACKEND, reason, timings)


def _finish(x1n, x2n, threshold, e_hat, scores, kept, network_ms, refine, focal, candidates,
            prob, max_iters) -> PipelineResult:
    """Refinement (or not) and verification of one pair after the network ran."""
    n = len(x1n)
    timings = {"network": network_ms}
    probabilities = np.clip(scores.astype(np.float64), 0.0, 1.0)
    t0 = time.perf_counter()
    backend = _backend(refine, focal)
    if backend is None:
        cand = np.zeros(0, np.int64)
        finite = np.all(np.isfinite(e_hat))
        E = essential_projection(e_hat) if finite else None
        failure = None if finite else "non-finite network E_hat"
        name = "BCLNET"
    else:
        name = f"BCLNET+{backend.name}"
        mode = candidates
        if mode == "auto":
            mode = "all" if backend.name == "USAC_PROSAC" else "kept"
        if mode == "kept":
            cand = np.sort(kept)
        elif mode == "verified":
            cand = np.flatnonzero(probabilities > 0.5)
            if len(cand) < MIN_CANDIDATES:
                cand = np.sort(kept)
        elif mode == "union":
            cand = np.union1d(kept, np.flatnonzero(probabilities > 0.5))
        else:  # "all"
            cand = np.arange(n, dtype=np.int64)
        # PROSAC samples the best-ranked first: order the candidates by probability (stable).
        order = np.argsort(-probabilities[cand], kind="stable")
        est = backend.estimate(x1n[cand], x2n[cand], threshold, prob=prob, max_iters=max_iters,
                               order=order)
        E = est.E if est.ok else None
        failure = None if est.ok else f"{backend.name} failed: {est.error}"
    timings["refine"] = _ms(t0)
    t0 = time.perf_counter()
    inliers = verify(E, x1n, x2n, threshold) if E is not None and np.all(np.isfinite(E)) \
        else np.zeros(n, bool)
    timings["verify"] = _ms(t0)
    why = failure or _accepted(E, inliers)
    if why is not None:
        return _fallback(x1n, x2n, threshold, f"degenerate {name} result: {why}", prob=prob,
                         max_iters=max_iters, focal=focal, probabilities=probabilities,
                         kept=kept, timings=timings)
    return PipelineResult(E, inliers, probabilities, kept, cand, name, None, timings)


def _model_device(model: BCLNet, device) -> torch.device:
    here = next(model.parameters()).device
    if device is None:
        return here
    device = torch.device(device)
    if device.type != here.type or (device.index is not None and device.index != here.index):
        raise ValueError(f"the model is on {here}, device={device}; move it with "
                         f"model.to({str(device)!r}) first")
    return here


def estimate_normalized_batch(model: BCLNet | None, pairs: Sequence[tuple[np.ndarray, np.ndarray]],
                              thresholds: float | Sequence[float], *,
                              refine: Refine = "USAC_MAGSAC", candidates: str = "auto",
                              prob: float = 0.999, max_iters: int = 1000, device=None,
                              focals: float | Sequence[float] | None = None,
                              batch_size: int = 16, no_model_reason: str | None = None
                              ) -> list[PipelineResult]:
    """``estimate_normalized`` for many pairs, one network forward per group of equal ``N``.

    Pairs are grouped by their number of correspondences and each group goes through the
    network in chunks of ``batch_size``; pairs are never padded (padding would change the
    network's k-NN graphs and its pooling), so every result equals the per-pair one up to
    float rounding of batched kernels. In float32 that rounding (~1e-6) can flip near-ties in
    the pruning top-k, so a batched result may keep a slightly different set than the
    per-pair call; a float64 model (``model.double()``) gives the same results to ~1e-12.
    The group's network time is split evenly over its pairs in ``timings["network"]``.

    Args:
        model: an eval-mode ``BCLNet``, or ``None`` (every pair falls back).
        pairs: ``[(x1n (N_i, 2), x2n (N_i, 2)), ...]`` normalised points.
        thresholds: one normalised threshold, or one per pair.
        refine, candidates, prob, max_iters, device: as in ``estimate_normalized``.
        focals: ``None``, one focal length (pixels) or one per pair (``estimate_normalized``).
        batch_size: most pairs per forward.
        no_model_reason: the ``fallback`` text when ``model`` is ``None``.
    Returns:
        One ``PipelineResult`` per pair, in input order.
    """
    pairs = [(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
             for a, b in pairs]
    for i, (a, b) in enumerate(pairs):
        if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape:
            raise ValueError(f"pair {i}: expected x1n and x2n of the same shape (N, 2), got "
                             f"{a.shape} and {b.shape}")
    if np.ndim(thresholds) == 0:
        thresholds = [float(thresholds)] * len(pairs)
    thresholds = [float(t) for t in thresholds]
    if len(thresholds) != len(pairs):
        raise ValueError(f"expected one threshold or {len(pairs)} (one per pair), got "
                         f"{len(thresholds)}")
    if focals is None or np.ndim(focals) == 0:
        focals = [None if focals is None else float(focals)] * len(pairs)
    focals = [None if f is None else float(f) for f in focals]
    if len(focals) != len(pairs):
        raise ValueError(f"expected one focal length or {len(pairs)} (one per pair), got "
                         f"{len(focals)}")
    _backend(refine)  # an unknown name fails before any work
    if candidates not in CANDIDATES:
        raise ValueError(f"candidates must be one of {CANDIDATES}, got {candidates!r}")
    results: list[PipelineResult | None] = [None] * len(pairs)
    groups: dict[int, list[int]] = {}
    for i, (a, _) in enumerate(pairs):
        n = len(a)
        if model is None:
            reason = no_model_reason or "no BCLNet model"
            results[i] = _fallback(*pairs[i], thresholds[i], reason, prob=prob,
                                   max_iters=max_iters, focal=focals[i])
        elif n < model.config.min_correspondences:
            reason = (f"too few correspondences for BCLNet: N={n} < "
                      f"{model.config.min_correspondences}")
            results[i] = _fallback(*pairs[i], thresholds[i], reason, prob=prob,
                                   max_iters=max_iters, focal=focals[i])
        else:
            groups.setdefault(n, []).append(i)
    if groups:
        dev = _model_device(model, device)
        dtype = next(model.parameters()).dtype  # float32 normally; float64 for exact checks
    for n, idx in groups.items():
        for start in range(0, len(idx), batch_size):
            chunk = idx[start:start + batch_size]
            x = torch.from_numpy(np.stack([np.concatenate(pairs[i], axis=1) for i in chunk]))
            t0 = time.perf_counter()
            with torch.inference_mode():
                out = model(x.to(device=dev, dtype=dtype))
            e_hat = out.E_hat.double().cpu().numpy()
            scores = out.scores.double().cpu().numpy()
            kept = out.kept[1].cpu().numpy().astype(np.int64)
            net_ms = _ms(t0) / len(chunk)
            for j, i in enumerate(chunk):
                results[i] = _finish(*pairs[i], thresholds[i], e_hat[j], scores[j], kept[j],
                                     net_ms, refine, focals[i], candidates, prob, max_iters)
    for r in results:
        if r.E is not None:  # OpenCV's USAC returns E at an arbitrary scale
            r.E = np.asarray(r.E, dtype=np.float64) / np.linalg.norm(r.E)
        r.timings["total"] = sum(r.timings.get(k, 0.0) for k in ("network", "refine", "verify"))
    return results


def estimate_normalized(model: BCLNet | None, x1n: np.ndarray, x2n: np.ndarray,
                        threshold: float, *, refine: Refine = "USAC_MAGSAC",
                        candidates: str = "auto", prob: float = 0.999, max_iters: int = 1000,
                        device=None, focal: float | None = None,
                        no_model_reason: str | None = None) -> PipelineResult:
    """Essential matrix and inlier mask of one pair with BCLNet (see the module docstring).

    Args:
        model: an eval-mode ``BCLNet`` (e.g. ``bclfilter.load_model()``), or ``None``.
        x1n, x2n: ``(N, 2)`` normalised points of image 1 and 2.
        threshold: inlier threshold in normalised units (pixels / focal length).
        refine: ``None`` (network only), a backend name (``bclfilter.estimators.BACKENDS``)
            or a backend object.
        candidates: which points the refinement sees: ``"auto"`` (PROSAC: ``"all"``;
            others: ``"kept"``), ``"kept"`` (the network's N/4), ``"verified"`` (probability
            > 0.5, or the kept set when fewer than ``MIN_CANDIDATES``), ``"union"`` (kept or
            verified), ``"all"``. PROSAC always samples in order of probability.
        prob, max_iters: passed to the refinement and the fallback.
        device: where the network runs; must be the model's device (default).
        focal: the (mean) focal length in pixels the points were normalised with. When given,
            OpenCV estimators run in a pixel-scaled frame (``PixelFrameBackend``), where
            OpenCV 5's USAC behaves as on pixel input; ``None``: on the normalised points.
        no_model_reason: the ``fallback`` text when ``model`` is ``None``.
    Returns:
        ``PipelineResult``.
    """
    return estimate_normalized_batch(model, [(x1n, x2n)], threshold, refine=refine,
                                     candidates=candidates, prob=prob, max_iters=max_iters,
                                     device=device, focals=focal,
                                     no_model_reason=no_model_reason)[0]
