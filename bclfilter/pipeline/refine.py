"""The estimator side of the pipeline: which points a backend sees, the refit on all points,
and the "never worse than the estimator alone" checks. All on normalized points (``(N, 2)``
float64) with a normalized threshold; tuning comes from a ``PipelineConfig``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bclfilter.geometry import essential_from_pose, recover_pose
from bclfilter.pipeline.acceptance import msac_score, verify
from bclfilter.pipeline.config import PipelineConfig
from bclfilter.robust import NORMALIZED_CAMERA, EssentialEstimate, import_poselib

__all__ = ["Model", "as_model", "iteration_bound", "narrow_guided", "ordering_uninformative",
           "pose_of",
           "refit", "select_candidates"]


@dataclass
class Model:
    """One candidate model of a pair: ``E (3, 3)`` (or ``None``), optionally its pose."""

    E: np.ndarray | None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    error: str | None = None


def as_model(est: EssentialEstimate) -> Model:
    """A backend's estimate as a ``Model`` (``E`` at unit Frobenius norm)."""
    if not est.ok:
        return Model(None, error=est.error)
    return Model(np.asarray(est.E, np.float64) / np.linalg.norm(est.E), est.R, est.t)


def _unit_essential(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    E = essential_from_pose(np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3))
    return E / max(np.linalg.norm(E), 1e-300)


def iteration_bound(backend_name: str, max_iters: int, config: PipelineConfig) -> int:
    """PoseLib behind the network gets ``max(max_iters, config.poselib_max_iters)``: its
    dynamic stopping ends most runs far earlier, and OpenCV's default 1000 is too few for it."""
    if backend_name == "POSELIB":
        return max(int(max_iters), config.poselib_max_iters)
    return max_iters


def pose_of(m: Model, x1n, x2n, threshold, config: PipelineConfig):
    """``(R, t)`` of a model: its own, or ``cv2.recoverPose`` on its inliers (or ``None``)."""
    if m.R is not None:
        return m.R, m.t
    inl = verify(m.E, x1n, x2n, threshold)
    if inl.sum() < config.min_inliers:
        return None
    R, t, _, good = recover_pose(m.E, x1n, x2n, mask=inl)
    if good == 0 or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    return R, t


def refit(m: Model, x1n: np.ndarray, x2n: np.ndarray, threshold: float,
          config: PipelineConfig, *, keep_if_worse: bool = True) -> Model:
    """The final refit of a model on ALL ``N`` points: PoseLib's Sampson-error bundle
    adjustment (``poselib.refine_relative_pose``, Cauchy loss at ``refit_scale * threshold``)
    on the model's inliers, ``config.refit_rounds`` times with the new inliers (an LO step).

    Args:
        m: the model. x1n, x2n: ``(N, 2)`` normalized points. threshold: normalized units.
        keep_if_worse: ``False`` keeps a round only when its MSAC score does not get worse.
    Returns:
        The refitted model (with ``R``, ``t``), or ``m`` when no pose could be had.
    """
    if m.E is None:
        return m
    pose = pose_of(m, x1n, x2n, threshold, config)
    if pose is None:
        return m
    poselib = import_poselib()
    best, best_score = m, msac_score(m.E, x1n, x2n, threshold)
    if m.R is None:
        best = Model(m.E, pose[0], pose[1])
    cur = poselib.CameraPose()
    cur.R, cur.t = pose[0], pose[1]
    opts = {"loss_type": "CAUCHY", "loss_scale": float(threshold) * config.refit_scale,
            "max_iterations": 25}
    for _ in range(config.refit_rounds):
        inl = verify(_unit_essential(cur.R, cur.t), x1n, x2n, threshold)
        if inl.sum() < config.min_inliers:
            break
        try:
            cur, _ = poselib.refine_relative_pose(
                np.ascontiguousarray(x1n[inl]), np.ascontiguousarray(x2n[inl]), cur,
                NORMALIZED_CAMERA, NORMALIZED_CAMERA, opts)
        except Exception:  # noqa: BLE001 - a refit that fails keeps the model
            break
        R, t = np.asarray(cur.R, np.float64), np.asarray(cur.t, np.float64).reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or np.linalg.norm(t) == 0:
            break
        t = t / np.linalg.norm(t)
        E = _unit_essential(R, t)
        score = msac_score(E, x1n, x2n, threshold)
        if score <= best_score or keep_if_worse:
            best, best_score = Model(E, R, t), score
    return best


def blend_ranks(probabilities: np.ndarray, quality: np.ndarray) -> np.ndarray:
    """``(N,)`` in (0, 1]: the mean of the network's and the matcher's rank fractions.

    Ranks, not values: the two scales (sigmoid probabilities; 1 - Lowe ratio or a LightGlue
    score) are not comparable, while "among the best tenth for both" is. Ties keep input
    order (stable sorts), so the blend is deterministic.
    """
    n = len(probabilities)
    out = np.zeros(n, np.float64)
    for v in (probabilities, quality):
        r = np.empty(n, np.float64)
        r[np.argsort(v, kind="stable")] = np.arange(1, n + 1)
        out += r / (2.0 * n)
    return out


def ordering_uninformative(probabilities: np.ndarray, inliers: np.ndarray,
                           config: PipelineConfig) -> str | None:
    """Why the network's ranking may not help for this pair (so a plain estimator run is
    compared with the guided one), or ``None``. Cheap: uses the guided model's inliers.

    Args:
        probabilities: ``(N,)`` the network's ranking. inliers: ``(N,)`` bool, the guided
            model's inliers over all points.
    Returns:
        The reason, one of: small N, degenerate probabilities, a high or a low inlier ratio
        of the guided model, a best-ranked quarter no richer in inliers than the whole.
    """
    n = len(probabilities)
    if n < config.small_n:
        return f"small N ({n} < {config.small_n})"
    if not np.all(np.isfinite(probabilities)) or np.ptp(probabilities) < 1e-6:
        return "degenerate network probabilities"
    ratio = float(inliers.mean()) if n else 0.0
    if ratio >= config.high_inlier_ratio:
        return f"high inlier ratio ({ratio:.2f} >= {config.high_inlier_ratio})"
    if ratio < config.low_inlier_ratio:
        return f"low inlier ratio of the guided model ({ratio:.3f} < {config.low_inlier_ratio})"
    top = np.argsort(-probabilities, kind="stable")[: max(n // 4, config.min_inliers)]
    top_ratio = float(inliers[top].mean())
    if top_ratio <= 1.1 * ratio:
        return (f"uninformative ranking (inlier ratio {top_ratio:.2f} in the best-ranked "
                f"quarter vs {ratio:.2f} overall)")
    return None


def select_candidates(mode: str, backend_name: str, n: int, kept: np.ndarray,
                      probabilities: np.ndarray, config: PipelineConfig,
                      rank: np.ndarray | None = None) -> tuple[str, np.ndarray]:
    """The points a backend sees: ``(resolved mode, sorted indices)``.

    ``"auto"`` resolves to ``"top"`` for PoseLib, ``"all"`` for PROSAC (it samples in the
    network's order) and below ``config.small_n`` points, else ``"kept"``. ``"top"`` takes the
    best of ``rank`` (default: ``probabilities``) in a number set by ``probabilities``.
    """
    rank = probabilities if rank is None else rank
    if mode == "auto":
        if backend_name == "POSELIB":
            mode = "top"
        else:
            mode = "all" if backend_name == "USAC_PROSAC" or n < config.small_n else "kept"
    if mode == "top":
        k = max(n // 4, min(n, config.top_min),
                min(n, math.ceil(config.top_verified * int(np.sum(probabilities > 0.5)))))
        cand = np.sort(np.argsort(-rank, kind="stable")[:k])
    elif mode == "kept":
        cand = np.sort(kept)
    elif mode == "verified":
        cand = np.flatnonzero(probabilities > 0.5)
        if len(cand) < config.min_candidates:
            cand = np.sort(kept)
    elif mode == "union":
        cand = np.union1d(kept, np.flatnonzero(probabilities > 0.5))
    else:  # "all"
        cand = np.arange(n, dtype=np.int64)
    return mode, cand


def narrow_guided(backend, model: Model, x1n, x2n, threshold, rank, prob, max_iters,
                  config: PipelineConfig) -> tuple[Model, np.ndarray | None, str]:
    """The best of ``model`` and the estimator on narrower best-ranked subsets
    (``config.narrow_divisors``), by MSAC score on all points.

    Returns:
        ``(model, its subset or None for the given model's, "top" or "top N/d")``.
    """
    n = len(x1n)
    order = np.argsort(-rank, kind="stable")
    best, best_score, which = model, msac_score(model.E, x1n, x2n, threshold), "top"
    subset, tried = None, set()
    for d in config.narrow_divisors:
        k = max(n // d, config.narrow_min)
        if k >= n or k in tried:  # small N: N/8 and N/16 both floor at narrow_min
            continue
        tried.add(k)
        sub = np.sort(order[:k])
        est = backend.estimate(x1n[sub], x2n[sub], threshold, prob=prob, max_iters=max_iters)
        if not est.ok:
            continue
        other = refit(as_model(est), x1n, x2n, threshold, config)
        score = msac_score(other.E, x1n, x2n, threshold)
        if score < best_score:
            best, best_score, which, subset = other, score, f"top N/{d}", sub
    return best, subset, which
