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
* **Default** (``refine="POSELIB"``, what an unnamed ``method`` gets): BCLNet ranks the
  matches; PoseLib's LO-RANSAC (5-point, Sampson-error bundle adjustment) runs on the
  ``max(N/4, min(N, TOP_MIN))`` best-ranked points (``candidates="top"``) with at most
  ``max(max_iters, POSELIB_MAX_ITERS)`` iterations; the pose is returned in ``R``, ``t``.
  Measured with ``benchmarks/estimation_experiments.py`` on Strecha (1024 px, SIFT 2000, 1 px,
  v1 weights), mAP5 / median error: gaps 2-4 plain NN: top subset 100.0 / 0.19 deg vs
  progressive sampling on all points in the network's order 95.0 / 0.20 (PoseLib alone at its
  own bounds 95.0 / 0.25); gaps 5-6 plain NN: 84.0 / 1.13 vs 64.0 / 1.18; gaps 2-4 ratio 0.8:
  the top subset with the smallest ``N/4`` lost (91.7), hence the ``TOP_MIN`` floor (100.0).
* **Named estimator** (``refine="RANSAC"``, ``"LMEDS"``, ``"USAC_*"`` incl.
  ``"USAC_PARALLEL"``, or a backend object): that estimator on network-guided candidates: by
  default (``candidates="auto"``) the ``N/4`` points the network kept (``"kept"``; at least
  ``min(N, model.config.min_kept)``, ``BCLNetConfig.kept_sizes``), ALL points
  in order of decreasing probability for ``USAC_PROSAC`` and below ``SMALL_N`` points. The
  paper's RANSAC post-processing, the points BCLNet's own verification accepts, is
  ``candidates="verified"``.
* **Refit** (every estimator path, the fallback too): :func:`refit` on all ``N`` points.
* **Never worse than the estimator alone**: where :func:`ordering_uninformative` says the
  ranking may not help (small ``N``, a high inlier ratio, a guided model that explains few
  points, near-constant probabilities, a best-ranked quarter no richer in inliers than the
  whole), the same estimator also runs plainly on all points and the lower
  :func:`msac_score` on all points wins (after a suspect guided model, only with
  ``LOW_RATIO_MARGIN`` times its inliers, and PoseLib on the narrower best-ranked subsets of
  ``NARROW_DIVISORS`` competes with the guided model first); ``selection`` reports it
  (``"narrow"``: which guided subset won) and its cost.
* **Keypoint prior** (``priors``): a mask from an independent filter (AdaLAM on cv2.KeyPoint
  frames, ``bclfilter.adalam``), combined as ``PRIOR_MODE`` says.
* **Fallback.** The named estimator (PoseLib when none was named) on all points, with the
  refit, when the network cannot run (no model, ``N`` below
  ``model.config.min_correspondences``) or its result is degenerate (``E`` missing or
  non-finite, fewer than ``MIN_INLIERS`` verified inliers, or inliers that are fewer than
  ``MIN_INLIERS`` distinct correspondences). ``fallback`` says why; it is ``None`` when the
  requested path produced the result. The API warns on every fallback.

When the network did not run, ``probabilities`` is the 0/1 fallback mask and ``kept`` is empty.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence, Union

import numpy as np
import torch

from .estimators import (NORMALISED_CAMERA, EssentialBackend, OpenCVBackend,
                         essential_from_Rt, get_backend, import_poselib)
from .geometry import recover_pose, sampson_distance
from .model import BCLNet

__all__ = ["CANDIDATES", "DEFAULT_BACKEND", "FALLBACK_BACKEND", "HIGH_INLIER_RATIO",
           "LOW_INLIER_RATIO", "LOW_RATIO_MARGIN", "MIN_CANDIDATES", "MIN_INLIERS",
           "PLAIN_MAX_ITERS", "SMALL_N", "PipelineResult", "PixelFrameBackend",
           "essential_projection", "estimate_normalized", "estimate_normalized_batch",
           "msac_score", "ordering_uninformative", "refit", "verify"]

#: Fewest verified inliers an estimate needs before it is accepted (the five-point minimum).
MIN_INLIERS = 5
#: Fewest candidates handed to a refinement backend before the network's kept set is used.
MIN_CANDIDATES = 16
#: The choices of which points a refinement backend sees (see ``estimate_normalized``).
CANDIDATES = ("auto", "top", "kept", "verified", "union", "all")
#: The "top" candidates: the ``max(N / 4, min(N, TOP_MIN), TOP_VERIFIED * V)`` best-ranked
#: points (at most N), ``V`` = the points the network's verification accepts (probability
#: > 0.5). The ``V`` term widens the subset where the network accepts more than N/4: on
#: high-inlier pairs a confident network's top N/4 can all be true inliers yet crowd into
#: part of the image (a plane, one object), and a pose fitted to them is off (measured on
#: rendered-v1's >= 30 % bucket, v2-run weights at step 2550: three pairs at 7-41 deg with the
#: top 500 at 99-100 % precision, 0.2-2.5 deg with the top 1000). ``TOP_VERIFIED = 0`` is the
#: former rule.
TOP_MIN = 400
TOP_VERIFIED = 1.25
#: The default estimator (PoseLib's LO-RANSAC, sampling in the network's order); also what the
#: fallback runs when no estimator was named.
DEFAULT_BACKEND = "POSELIB"
FALLBACK_BACKEND = DEFAULT_BACKEND
#: Below this N an estimator that would see the kept N/4 sees all points in the network's
#: order, and a plain run competes with the guided one. Measured with
#: ``benchmarks/small_n.py --pairs 100`` (random easy cases, N 32-99, v1 weights): share of
#: rotation errors > 5 deg with method=cv2.RANSAC on the kept N/4: 26.2 % (N 32-63) / 24.1 %
#: (N 64-99); on all points in order: 7.1 / 6.9 %; cv2.findEssentialMat RANSAC alone: 9.5 /
#: 6.9 %; the default path 4.8 / 0.0 % (USAC_MAGSAC alone 4.8 / 0.0 %).
SMALL_N = 100
#: PoseLib's iteration bound in the pipeline: ``max(max_iters, POSELIB_MAX_ITERS)`` (its
#: dynamic stopping rule ends most runs far earlier; OpenCV's default 1000 is too few for
#: PoseLib on low inlier ratios: Strecha gaps 2-4 plain NN, PoseLib alone mAP5 53.3 at 1000,
#: 95.0 at PoseLib's own 100000).
POSELIB_MAX_ITERS = 10000
#: How a keypoint prior (AdaLAM's mask from cv2.KeyPoint frames and match scores, see
#: ``bclfilter.adalam``) is combined with the network: "second" (a second opinion: the
#: estimator on the prior's matches, the better MSAC score on all points wins), "order" (the
#: prior's matches ranked first) or "prefilter" (the estimator sees only the prior's matches,
#: then the refit on all points). Measured with ``benchmarks/estimation_experiments.py`` on
#: Strecha gaps 5-6, plain NN (25 pairs), mAP5 / median error: prefilter 92.0 / 0.40 deg,
#: second opinion 88.0 / 0.53, order 88.0 / 0.73, no prior 80.0 / 1.25.
PRIOR_MODE = "prefilter"
#: Inlier ratio (of the guided model, over all points) from which a plain run competes.
#: Tried lower (0.3, ``bclfilter bench --methods default --max-iters 10000``, v1 weights):
#: synthetic-v1 40 % bucket 79.0 -> 81.0 mAP5 (PoseLib alone 86.0), but rendered-v1 >= 30 %
#: bucket 100.0 -> 96.9 (the MSAC score picked a worse plain model); so it stays 0.6.
HIGH_INLIER_RATIO = 0.6
#: Inlier ratio below which the guided model is suspect (it explains few points: possibly a
#: wrong local optimum on a pair where the ranking did not help). A plain run with PoseLib's
#: own iteration bound ``PLAIN_MAX_ITERS`` competes and replaces the guided model only if it
#: has a better MSAC score AND at least ``LOW_RATIO_MARGIN`` times its inliers. Measured (v1
#: weights): on Strecha gaps 2-4 plain NN the two pairs the default got wrong had guided
#: inlier ratios 0.039 and 0.025 (every correct one >= 0.067); PoseLib at 100,000 iterations
#: fixes one of them (0.2 deg, about 3x the guided model's inliers). Without the margin the
#: rule took synthetic-v1's 5 % bucket from 31.0 to 21.0 mAP5: there the plain models that won
#: on MSAC were wrong with 0.96-1.32x the guided model's inliers.
LOW_INLIER_RATIO = 0.05
LOW_RATIO_MARGIN = 1.5
#: PoseLib's iteration bound for that plain run (PoseLib's own default maximum).
PLAIN_MAX_ITERS = 100_000
#: For a suspect guided model (``LOW_INLIER_RATIO``), the estimator also runs on narrower
#: best-ranked subsets, ``N / d`` points for each ``d`` here (at least ``NARROW_MIN``), and the
#: best MSAC score on all points among the guided models wins before the plain run competes.
#: On pairs with 2-4 % inliers the top N/4 holds too few inliers for the sampler while the
#: top N/8 holds the right model (Strecha gaps 5-6, plain NN, fountain-P11 4-10 with the
#: step-11,500 weights: top 500 16.0 deg / 50 inliers, top 250 0.3 deg / 60 inliers).
#: Measured: README "Narrower guided runs". ``()`` turns it off.
NARROW_DIVISORS = (8, 16)
NARROW_MIN = 64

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
        kept: ``(M,)`` int64 indices of the ``M = N/4`` points (``config.kept_sizes(N)[1]``)
            the network kept for its eight-point (best first); empty when the network did not
            run.
        candidates: ``(C,)`` int64 indices handed to the refinement backend (all ``N`` for
            PROSAC and the fallback, empty for the network-only path).
        backend: what produced ``E``: ``"BCLNET"``, ``"BCLNET+<backend>"``, or the fallback's
            backend name.
        fallback: why the fallback ran, or ``None``.
        timings: milliseconds per stage: ``network``, ``refine``, ``verify``, ``total``.
        R, t: ``(3, 3)`` and unit ``(3,)`` relative pose (``X2 = R X1 + t``) of ``E`` when an
            estimator produced it (``None`` on the network-only path or without ``E``).
        selection: the never-worse check when it ran: ``{"reason", "kept": "guided" |
            "plain", "ms"}``, else ``None``.
    """

    E: np.ndarray | None
    inliers: np.ndarray
    probabilities: np.ndarray
    kept: np.ndarray
    candidates: np.ndarray
    backend: str
    fallback: str | None
    timings: dict[str, float] = field(default_factory=dict)
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    selection: dict | None = None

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


def _squared(threshold: float) -> float:
    """``threshold ** 2`` as a float, ``inf`` where it overflows (a threshold of 1e300 px is
    accepted as OpenCV accepts it: every point is an inlier); ``**`` would raise there."""
    t = float(threshold)
    return t * t


def verify(E: np.ndarray, x1n: np.ndarray, x2n: np.ndarray, threshold: float) -> np.ndarray:
    """OpenCV's inlier test for an essential matrix, over all points.

    Args:
        E: ``(3, 3)``. x1n, x2n: ``(N, 2)`` normalised points. threshold: normalised units.
    Returns:
        ``(N,)`` bool: squared Sampson distance ``<= threshold ** 2``.
    """
    return _sampson_np(E, x1n, x2n) <= _squared(threshold)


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


def _accepted(E: np.ndarray | None, inliers: np.ndarray, x1n=None, x2n=None) -> str | None:
    """Why an estimate is degenerate, or None if it is usable."""
    if E is None:
        return "no essential matrix"
    if not np.all(np.isfinite(E)):
        return "non-finite essential matrix"
    if inliers.sum() < MIN_INLIERS:
        return f"only {int(inliers.sum())} verified inliers (< {MIN_INLIERS})"
    if x1n is not None:
        distinct = len(np.unique(np.concatenate([x1n[inliers], x2n[inliers]], axis=1), axis=0))
        if distinct < MIN_INLIERS:
            return f"the inliers are only {distinct} distinct correspondences (< {MIN_INLIERS})"
    return None


def msac_score(E: np.ndarray | None, x1n: np.ndarray, x2n: np.ndarray, threshold: float
               ) -> float:
    """MSAC cost of ``E`` on all points: ``sum(min(d_sampson^2, threshold^2))`` (lower is
    better; ``inf`` without a finite ``E``). The "never worse" selection compares models by it.

    Args:
        E: ``(3, 3)`` or ``None``. x1n, x2n: ``(N, 2)`` normalised. threshold: normalised.
    """
    if E is None or not np.all(np.isfinite(E)):
        return float("inf")
    d = _sampson_np(E, x1n, x2n)
    return float(np.minimum(d, _squared(threshold)).sum())


def _sampson_np(E, x1n, x2n) -> np.ndarray:
    x = torch.from_numpy(np.concatenate([x1n, x2n], axis=1).astype(np.float64))[None]
    return sampson_distance(x, torch.from_numpy(np.asarray(E, dtype=np.float64))[None])[0].numpy()


@dataclass
class _Model:
    """One candidate model during a pair's estimation (private)."""

    E: np.ndarray | None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    error: str | None = None


def _as_model(est) -> _Model:
    if not est.ok:
        return _Model(None, error=est.error)
    return _Model(np.asarray(est.E, np.float64) / np.linalg.norm(est.E), est.R, est.t)


def _pose_of(m: _Model, x1n, x2n, threshold) -> tuple[np.ndarray, np.ndarray] | None:
    """``(R, t)`` of a model: its own, or ``cv2.recoverPose`` on its inliers."""
    if m.R is not None:
        return m.R, m.t
    inl = verify(m.E, x1n, x2n, threshold)
    if inl.sum() < MIN_INLIERS:
        return None
    R, t, _, good = recover_pose(m.E, x1n, x2n, mask=inl)
    if good == 0 or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    return R, t


def refit(m: _Model, x1n: np.ndarray, x2n: np.ndarray, threshold: float, *,
          rounds: int = 2, loss: str = "CAUCHY", scale: float = 0.25,
          keep_if_worse: bool = True) -> _Model:
    """The final refit of a model on ALL ``N`` points: PoseLib's Sampson-error bundle
    adjustment (``poselib.refine_relative_pose``, Cauchy loss at ``scale * threshold``) on
    the model's inliers over all points, repeated ``rounds`` times with the new inliers (an
    LO step). Measured on Strecha gaps 2-4 (``benchmarks/estimation_experiments.py``, top-k
    PoseLib): median error plain NN 0.13 deg with these defaults vs 0.19 with a Cauchy loss at
    the threshold kept only when the MSAC score improves (ratio 0.8: 0.10 vs 0.12), same
    mAP5. ``keep_if_worse=False`` keeps a refit only when its MSAC score on all points is
    not worse.

    Args:
        m: the model (``E``, optionally its ``R, t``).
        x1n, x2n: ``(N, 2)`` normalised points. threshold: normalised units.
    Returns:
        The refitted model (with ``R``, ``t``), or ``m`` when the refit did not improve.
    """
    if m.E is None:
        return m
    pose = _pose_of(m, x1n, x2n, threshold)
    if pose is None:
        return m
    poselib = import_poselib()
    best, best_score = m, msac_score(m.E, x1n, x2n, threshold)
    if m.R is None:
        best = _Model(m.E, pose[0], pose[1])
    cur = poselib.CameraPose()
    cur.R, cur.t = pose[0], pose[1]
    opts = {"loss_type": loss, "loss_scale": float(threshold) * scale, "max_iterations": 25}
    for _ in range(rounds):
        E_cur = essential_from_Rt(cur.R, cur.t)
        inl = verify(E_cur, x1n, x2n, threshold)
        if inl.sum() < MIN_INLIERS:
            break
        try:
            cur, _ = poselib.refine_relative_pose(
                np.ascontiguousarray(x1n[inl]), np.ascontiguousarray(x2n[inl]), cur,
                NORMALISED_CAMERA, NORMALISED_CAMERA, opts)
        except Exception:  # noqa: BLE001 - a refit that fails keeps the model
            break
        R, t = np.asarray(cur.R, np.float64), np.asarray(cur.t, np.float64).reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or np.linalg.norm(t) == 0:
            break
        t = t / np.linalg.norm(t)
        E = essential_from_Rt(R, t)
        score = msac_score(E, x1n, x2n, threshold)
        if score <= best_score or keep_if_worse:
            best, best_score = _Model(E, R, t), score
    return best


def ordering_uninformative(probabilities: np.ndarray, inliers: np.ndarray,
                           n_small: int) -> str | None:
    """Why the network's ranking may not help for this pair (so a plain estimator run is
    compared with the guided one), or ``None``. Cheap: uses the guided model's inliers.

    * fewer than ``n_small`` points (the network's statistics are weak, a plain run is cheap);
    * a high inlier ratio (``>= HIGH_INLIER_RATIO``: any sampler succeeds, a plain run costs
      little and the ranking adds nothing);
    * a low inlier ratio of the guided model (``< LOW_INLIER_RATIO``: it explains few points;
      the plain model must then also have ``LOW_RATIO_MARGIN`` times its inliers to win);
    * a degenerate network output (non-finite or near-constant probabilities);
    * the best-ranked quarter holds no more inliers than the whole set (``<= 1.1x`` the
      overall inlier ratio): the ordering carries no information, or is adversarial.
    """
    n = len(probabilities)
    if n < n_small:
        return f"small N ({n} < {n_small})"
    if not np.all(np.isfinite(probabilities)) or np.ptp(probabilities) < 1e-6:
        return "degenerate network probabilities"
    ratio = float(inliers.mean()) if n else 0.0
    if ratio >= HIGH_INLIER_RATIO:
        return f"high inlier ratio ({ratio:.2f} >= {HIGH_INLIER_RATIO})"
    if ratio < LOW_INLIER_RATIO:
        return f"low inlier ratio of the guided model ({ratio:.3f} < {LOW_INLIER_RATIO})"
    top = np.argsort(-probabilities, kind="stable")[: max(n // 4, MIN_INLIERS)]
    top_ratio = float(inliers[top].mean())
    if top_ratio <= 1.1 * ratio:
        return (f"uninformative ranking (inlier ratio {top_ratio:.2f} in the best-ranked "
                f"quarter vs {ratio:.2f} overall)")
    return None


def _iters(backend, max_iters: int) -> int:
    return max(int(max_iters), POSELIB_MAX_ITERS) if backend.name == "POSELIB" else max_iters


def _fallback(x1n, x2n, threshold, reason, *, prob, max_iters, focal=None, probabilities=None,
              kept=None, timings=None, backend: Refine = None) -> PipelineResult:
    """The named (or default) estimator on ALL points, with the refit; ``reason`` says why."""
    timings = dict(timings or {})
    t0 = time.perf_counter()
    be = _backend(backend if backend is not None else FALLBACK_BACKEND, focal)
    max_iters = _iters(be, max_iters)
    est = be.estimate(x1n, x2n, threshold, prob=prob, max_iters=max_iters)
    m = refit(_as_model(est), x1n, x2n, threshold) if est.ok else _as_model(est)
    timings["refine"] = timings.get("refine", 0.0) + _ms(t0)
    t0 = time.perf_counter()
    n = len(x1n)
    E = m.E
    inliers = verify(E, x1n, x2n, threshold) if E is not None else np.zeros(n, bool)
    timings["verify"] = timings.get("verify", 0.0) + _ms(t0)
    why = _accepted(E, inliers, x1n, x2n)
    if E is not None and why is not None:
        reason = f"{reason}; the fallback failed too ({why})"
        E, m.R, m.t, inliers = None, None, None, np.zeros(n, bool)
    elif E is None:
        reason = f"{reason}; the fallback failed too ({est.error})"
    if probabilities is None:
        probabilities = inliers.astype(np.float64)
    return PipelineResult(E, inliers, probabilities,
                          kept if kept is not None else np.zeros(0, np.int64),
                          np.arange(n, dtype=np.int64), be.name, reason, timings, R=m.R,
                          t=m.t)


def _candidates(mode: str, backend_name: str, n: int, kept, probabilities) -> tuple[str, np.ndarray]:
    if mode == "auto":
        # PoseLib: its plain LO-RANSAC on the best-ranked points (measured best, see the
        # module docstring); PROSAC samples ALL points in the network's order; the others see
        # the kept N/4, or all points (in order) below SMALL_N, where N/4 is too few.
        if backend_name == "POSELIB":
            mode = "top"
        else:
            mode = "all" if backend_name == "USAC_PROSAC" or n < SMALL_N else "kept"
    if mode == "top":
        k = max(n // 4, min(n, TOP_MIN),
                min(n, math.ceil(TOP_VERIFIED * int(np.sum(probabilities > 0.5)))))
        cand = np.sort(np.argsort(-probabilities, kind="stable")[:k])
    elif mode == "kept":
        cand = np.sort(kept)
    elif mode == "verified":
        cand = np.flatnonzero(probabilities > 0.5)
        if len(cand) < MIN_CANDIDATES:
            cand = np.sort(kept)
    elif mode == "union":
        cand = np.union1d(kept, np.flatnonzero(probabilities > 0.5))
    else:  # "all"
        cand = np.arange(n, dtype=np.int64)
    return mode, cand


def _narrow_guided(backend, model: _Model, x1n, x2n, threshold, rank, prob, max_iters
                   ) -> tuple[_Model, np.ndarray | None, str]:
    """The best of ``model`` and the estimator on narrower best-ranked subsets
    (``NARROW_DIVISORS``), by MSAC score on all points: ``(model, its subset (None: the given
    model's), "top" or "top N/d")``."""
    n = len(x1n)
    order = np.argsort(-rank, kind="stable")
    best, best_score, which = model, msac_score(model.E, x1n, x2n, threshold), "top"
    subset, tried = None, set()
    for d in NARROW_DIVISORS:
        k = max(n // d, NARROW_MIN)
        if k >= n or k in tried:  # small N: N/8 and N/16 both floor at NARROW_MIN
            continue
        tried.add(k)
        sub = np.sort(order[:k])
        est = backend.estimate(x1n[sub], x2n[sub], threshold, prob=prob, max_iters=max_iters)
        if not est.ok:
            continue
        other = refit(_as_model(est), x1n, x2n, threshold)
        score = msac_score(other.E, x1n, x2n, threshold)
        if score < best_score:
            best, best_score, which, subset = other, score, f"top N/{d}", sub
    return best, subset, which


def _finish(x1n, x2n, threshold, e_hat, scores, kept, network_ms, refine, focal, candidates,
            prob, max_iters, prior=None) -> PipelineResult:
    """Refinement (or not), the never-worse selection, the refit and verification of one pair
    after the network ran."""
    n = len(x1n)
    timings = {"network": network_ms}
    probabilities = np.clip(np.nan_to_num(scores.astype(np.float64), nan=0.0), 0.0, 1.0)
    t0 = time.perf_counter()
    backend = _backend(refine, focal)
    selection = None
    if backend is None:
        cand = np.zeros(0, np.int64)
        finite = np.all(np.isfinite(e_hat))
        model = _Model(essential_projection(e_hat) if finite else None)
        failure = None if finite else "non-finite network E_hat"
        name = "BCLNET"
    else:
        name = f"BCLNET+{backend.name}"
        rank = probabilities
        if prior is not None and PRIOR_MODE == "order":
            rank = probabilities + prior  # the prior's matches first, each group by probability
        mode, cand = _candidates(candidates, backend.name, n, kept, rank)
        if prior is not None and PRIOR_MODE == "prefilter" and prior.sum() >= MIN_CANDIDATES:
            mode, cand = "prior", np.flatnonzero(prior)
        max_iters = _iters(backend, max_iters)
        # samplers that use a ranking (PROSAC; PoseLib's progressive sampling) take the
        # best-ranked first (stable); PoseLib samples uniformly within the "top" subset
        order = (None if mode in ("top", "prior")
                 else np.argsort(-rank[cand], kind="stable"))
        est = backend.estimate(x1n[cand], x2n[cand], threshold, prob=prob, max_iters=max_iters,
                               order=order)
        model = _as_model(est)
        failure = None if est.ok else f"{backend.name} failed: {est.error}"
        if est.ok:
            model = refit(model, x1n, x2n, threshold)
            # never worse than the estimator alone: where the ranking may not help, a plain
            # run on all points competes by MSAC score on all points
            # (not after a prefilter by an independent prior: the ranking was not used)
            why = None if mode == "prior" else ordering_uninformative(
                probabilities, verify(model.E, x1n, x2n, threshold), SMALL_N)
            if why is not None:
                t1 = time.perf_counter()
                low = why.startswith("low inlier ratio")
                narrow = None
                if low and mode == "top" and NARROW_DIVISORS:
                    model, sub, narrow = _narrow_guided(backend, model, x1n, x2n, threshold,
                                                        rank, prob, max_iters)
                    cand = cand if sub is None else sub
                plain = backend.estimate(
                    x1n, x2n, threshold, prob=prob,
                    max_iters=max(max_iters, PLAIN_MAX_ITERS) if low and
                    backend.name == "POSELIB" else max_iters)
                other = refit(_as_model(plain), x1n, x2n, threshold) if plain.ok else None
                won = (other is not None and msac_score(other.E, x1n, x2n, threshold)
                       < msac_score(model.E, x1n, x2n, threshold))
                if won and low:  # a suspect guided model yields only to clearly more support
                    won = (verify(other.E, x1n, x2n, threshold).sum()
                           >= LOW_RATIO_MARGIN * verify(model.E, x1n, x2n, threshold).sum())
                if won:
                    model, cand = other, np.arange(n, dtype=np.int64)
                selection = {"reason": why, "kept": "plain" if won else "guided",
                             "ms": _ms(t1)}
                if narrow is not None:
                    selection["narrow"] = narrow
            if prior is not None and PRIOR_MODE == "second" and prior.sum() >= MIN_CANDIDATES:
                # a second opinion: the estimator on the prior's matches, merged by MSAC score
                sel = np.flatnonzero(prior)
                t1 = time.perf_counter()
                alt = backend.estimate(x1n[sel], x2n[sel], threshold, prob=prob,
                                       max_iters=max_iters)
                other = refit(_as_model(alt), x1n, x2n, threshold) if alt.ok else None
                won = (other is not None and msac_score(other.E, x1n, x2n, threshold)
                       < msac_score(model.E, x1n, x2n, threshold))
                if won:
                    model, cand = other, sel
                selection = {**(selection or {}), "prior": "prior" if won else "network",
                             "prior_ms": _ms(t1)}
    timings["refine"] = _ms(t0)
    t0 = time.perf_counter()
    E = model.E
    inliers = verify(E, x1n, x2n, threshold) if E is not None and np.all(np.isfinite(E)) \
        else np.zeros(n, bool)
    timings["verify"] = _ms(t0)
    why = failure or _accepted(E, inliers, x1n, x2n)
    if why is not None:
        return _fallback(x1n, x2n, threshold, f"degenerate {name} result: {why}", prob=prob,
                         max_iters=max_iters, focal=focal, probabilities=probabilities,
                         kept=kept, timings=timings, backend=backend)
    return PipelineResult(E, inliers, probabilities, kept, cand, name, None, timings,
                          R=model.R, t=model.t, selection=selection)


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
                              refine: Refine = DEFAULT_BACKEND, candidates: str = "auto",
                              prob: float = 0.999, max_iters: int = 1000, device=None,
                              focals: float | Sequence[float] | None = None,
                              batch_size: int = 16, no_model_reason: str | None = None,
                              priors: Sequence[np.ndarray | None] | None = None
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
        priors: ``None`` or one ``(N_i,)`` bool mask (or ``None``) per pair: matches an
            independent filter accepts (AdaLAM on keypoint frames), merged as ``PRIOR_MODE``
            says.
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
    priors = [None] * len(pairs) if priors is None else [
        None if q is None else np.asarray(q, bool).reshape(-1) for q in priors]
    if len(priors) != len(pairs) or any(q is not None and len(q) != len(a)
                                        for q, (a, _) in zip(priors, pairs)):
        raise ValueError("expected one prior mask of N_i elements (or None) per pair")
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
                                   max_iters=max_iters, focal=focals[i], backend=refine)
        elif n < model.config.min_correspondences:
            reason = (f"too few correspondences for BCLNet: N={n} < "
                      f"{model.config.min_correspondences}")
            results[i] = _fallback(*pairs[i], thresholds[i], reason, prob=prob,
                                   max_iters=max_iters, focal=focals[i], backend=refine)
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
            # network only: the verification of its E; an estimator: the ranking it is
            # guided by (the first solve's scores; the same where the config has no re-solves)
            scores = (out.scores if refine is None else out.guide_scores).double().cpu().numpy()
            kept = out.kept[1].cpu().numpy().astype(np.int64)
            net_ms = _ms(t0) / len(chunk)
            for j, i in enumerate(chunk):
                results[i] = _finish(*pairs[i], thresholds[i], e_hat[j], scores[j], kept[j],
                                     net_ms, refine, focals[i], candidates, prob, max_iters,
                                     priors[i])
    for r in results:
        if r.E is not None:  # OpenCV's USAC returns E at an arbitrary scale
            r.E = np.asarray(r.E, dtype=np.float64) / np.linalg.norm(r.E)
        r.timings["total"] = sum(r.timings.get(k, 0.0) for k in ("network", "refine", "verify"))
    return results


def estimate_normalized(model: BCLNet | None, x1n: np.ndarray, x2n: np.ndarray,
                        threshold: float, *, refine: Refine = DEFAULT_BACKEND,
                        candidates: str = "auto", prob: float = 0.999, max_iters: int = 1000,
                        device=None, focal: float | None = None,
                        no_model_reason: str | None = None,
                        prior: np.ndarray | None = None) -> PipelineResult:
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
        prior: optional ``(N,)`` bool, the matches an independent filter accepts (AdaLAM on
            keypoint frames, ``bclfilter.adalam``), merged as ``PRIOR_MODE`` says.
    Returns:
        ``PipelineResult``.
    """
    return estimate_normalized_batch(model, [(x1n, x2n)], threshold, refine=refine,
                                     candidates=candidates, prob=prob, max_iters=max_iters,
                                     device=device, focals=focal,
                                     no_model_reason=no_model_reason,
                                     priors=None if prior is None else [prior])[0]
