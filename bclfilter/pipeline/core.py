"""The BCLNet pipeline on normalized coordinates: network, guided estimator, refit,
verification, fallback.

This is the core behind ``bclfilter.find_essential_bcl``; it takes correspondences already
normalized by the intrinsics (``K^-1 [u v 1]``) and a threshold in the same units (OpenCV's
pixel threshold over the focal length), and checks nothing but shapes (``bclfilter.api``
checks its inputs).

    res = estimate_normalized(model, x1n, x2n, threshold=1.0 / f)   # f: mean focal (px)
    res.E              # (3, 3) float64, or None
    res.inliers        # (N,) bool
    res.probabilities  # (N,) float in [0, 1]

The paths (the acceptance rule and the inlier test of ``pipeline.acceptance`` in all of them):

* **Network only** (``refine=None``, the paper's path): the network's weighted eight-point
  ``E_hat`` projected onto the essential manifold.
* **Default** (``refine="POSELIB"``): BCLNet ranks the matches; PoseLib's LO-RANSAC runs on
  the best-ranked points (``candidates="top"``).
* **Named estimator** (``"RANSAC"``, ``"LMEDS"``, ``"USAC_*"``, or a backend object): that
  estimator on the network's kept points (all points in order for PROSAC and small N).
* **Refit** on all ``N`` points (``refine.refit``), every estimator path.
* **Never worse than the estimator alone**: where ``refine.ordering_uninformative`` says
  the ranking may not help, a plain run on all points competes by MSAC score; ``selection``
  reports it.
* **Keypoint prior** (``priors``): where an independent filter (AdaLAM on keypoint frames,
  ``pipeline.prior``) accepts enough matches, the estimator sees only those.
* **Clean-input shortcut** (``config.clean_inlier_ratio``, 0.6 by default): where a short
  PoseLib run on all points finds a model with that inlier ratio (LightGlue and
  ratio-tested sets), the network is skipped.
* **Fallback**: the named estimator (PoseLib when none was named) on all points, when the
  network cannot run or its result is degenerate; ``fallback`` says why.

``docs/decisions.md`` has the measurements behind each rule.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence, Union

import numpy as np
import torch

from bclfilter.geometry import essential_projection
from bclfilter.model import BCLNet
from bclfilter.model.bclnet import verification_scores
from bclfilter.pipeline.acceptance import msac_score, rejection, verify
from bclfilter.pipeline.config import CANDIDATES, DEFAULT_BACKEND, PipelineConfig
from bclfilter.pipeline.refine import (
    Model,
    as_model,
    blend_ranks,
    iteration_bound,
    narrow_guided,
    ordering_uninformative,
    refit,
    select_candidates,
)
from bclfilter.robust import EssentialBackend, get_backend
from bclfilter.robust.poselib import PoseLibBackend
from bclfilter.threads import network_threads

__all__ = ["PipelineResult", "clean_shortcut", "estimate_normalized",
           "estimate_normalized_batch", "fallback", "finish"]

_DEFAULT_CONFIG = PipelineConfig()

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
        timings: milliseconds per stage: ``network``, ``refine``, ``verify``, ``total``;
            ``refine`` splits into ``guided`` (the estimator on the candidates), ``refit``
            and ``compete`` (the never-worse check) where they ran.
        R, t: ``(3, 3)`` and unit ``(3,)`` relative pose (``X2 = R X1 + t``) of ``E`` when an
            estimator produced it (``None`` on the network-only path or without ``E``).
        selection: the never-worse check when it ran: ``{"reason", "kept": "guided" |
            "plain", "ms"}``, else ``None``.
        network_points: how many points the network saw when it saw a subset
            (``PipelineConfig.network_max_points``), else ``None``.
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
    network_points: int | None = None

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def _backend(refine: Refine, focal: float | None = None) -> EssentialBackend | None:
    """The refinement backend; OpenCV methods run in the pixel frame when ``focal`` is known."""
    if refine is None or hasattr(refine, "estimate"):
        return refine
    return get_backend(refine, focal=focal)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def fallback(x1n, x2n, threshold, reason, *, prob, max_iters, focal=None, probabilities=None,
             kept=None, timings=None, backend: Refine = None,
             config: PipelineConfig = _DEFAULT_CONFIG) -> PipelineResult:
    """The named (or default) estimator on ALL points, with the refit; ``reason`` says why.

    Args:
        x1n, x2n: ``(N, 2)`` normalized points. threshold: normalized units.
        reason: the ``fallback`` text of the result.
        probabilities, kept: the network's, when it ran. backend: the estimator (default
            PoseLib).
    """
    timings = dict(timings or {})
    t0 = time.perf_counter()
    be = _backend(backend if backend is not None else DEFAULT_BACKEND, focal)
    max_iters = iteration_bound(be.name, max_iters, config)
    est = be.estimate(x1n, x2n, threshold, prob=prob, max_iters=max_iters)
    m = refit(as_model(est), x1n, x2n, threshold, config) if est.ok else as_model(est)
    timings["refine"] = timings.get("refine", 0.0) + _ms(t0)
    t0 = time.perf_counter()
    n = len(x1n)
    E = m.E
    inliers = verify(E, x1n, x2n, threshold) if E is not None else np.zeros(n, bool)
    timings["verify"] = timings.get("verify", 0.0) + _ms(t0)
    why = rejection(E, inliers, x1n, x2n, config.min_inliers)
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


def _plain_competes(backend, model: Model, cand, why, mode, x1n, x2n, threshold, rank, prob,
                    max_iters, config: PipelineConfig):
    """The never-worse check: narrower guided runs (suspect model), then a plain run on all
    points; the better MSAC score wins. Returns ``(model, candidates, selection)``."""
    n = len(x1n)
    t1 = time.perf_counter()
    low = why.startswith("low inlier ratio")
    narrow = None
    if low and mode == "top" and config.narrow_divisors:
        model, sub, narrow = narrow_guided(backend, model, x1n, x2n, threshold, rank, prob,
                                           max_iters, config)
        cand = cand if sub is None else sub
    plain = backend.estimate(
        x1n, x2n, threshold, prob=prob,
        max_iters=max(max_iters, config.plain_max_iters) if low and backend.name == "POSELIB"
        else max_iters)
    other = refit(as_model(plain), x1n, x2n, threshold, config) if plain.ok else None
    won = (other is not None and msac_score(other.E, x1n, x2n, threshold)
           < msac_score(model.E, x1n, x2n, threshold))
    if won and low:  # a suspect guided model yields only to clearly more support
        won = (verify(other.E, x1n, x2n, threshold).sum()
               >= config.low_ratio_margin * verify(model.E, x1n, x2n, threshold).sum())
    if won:
        model, cand = other, np.arange(n, dtype=np.int64)
    selection = {"reason": why, "kept": "plain" if won else "guided", "ms": _ms(t1)}
    if narrow is not None:
        selection["narrow"] = narrow
    return model, cand, selection


def finish(x1n, x2n, threshold, e_hat, scores, kept, network_ms, refine, focal, candidates,
           prob, max_iters, prior=None, config: PipelineConfig = _DEFAULT_CONFIG,
           quality=None) -> PipelineResult:
    """Everything after the network for one pair: the guided estimator (or the network's own
    ``E``), the never-worse check, the refit, verification, and the fallback if degenerate.

    Args:
        x1n, x2n: ``(N, 2)`` normalized points. threshold: normalized units.
        e_hat: ``(3, 3)`` the network's E. scores: ``(N,)`` its ranking. kept: ``(M,)`` the
            indices it kept. network_ms: its time. prior: optional ``(N,)`` bool mask.
        refine, focal, candidates, prob, max_iters: as in ``estimate_normalized``.
        quality: optional ``(N,)`` matcher confidence: the estimator's order and checks
            follow ``blend_ranks(scores, quality)`` instead of the network alone, and with
            ``candidates="auto"`` it sees all points in that order.
    """
    n = len(x1n)
    timings = {"network": network_ms}
    probabilities = np.clip(np.nan_to_num(scores.astype(np.float64), nan=0.0), 0.0, 1.0)
    t0 = time.perf_counter()
    backend = _backend(refine, focal)
    selection = None
    if backend is None:
        cand = np.zeros(0, np.int64)
        finite = np.all(np.isfinite(e_hat))
        model = Model(essential_projection(e_hat) if finite else None)
        failure = None if finite else "non-finite network E_hat"
        name = "BCLNET"
    else:
        name = f"BCLNET+{backend.name}"
        rank = probabilities if quality is None else blend_ranks(probabilities, quality)
        if quality is not None and candidates == "auto":
            # with the matcher's confidence, every point in the blended order (PoseLib's
            # progressive sampling): on mutual-NN DISK matches it beat the blend within the
            # network's subset by 4 mAP5 points (docs/decisions.md)
            candidates = "all"
        mode, cand = select_candidates(candidates, backend.name, n, kept, probabilities, config,
                                       rank=rank)
        if prior is not None and prior.sum() >= config.min_candidates:
            mode, cand = "prior", np.flatnonzero(prior)
        max_iters = iteration_bound(backend.name, max_iters, config)
        # samplers that use a ranking (PROSAC; PoseLib's progressive sampling) take the
        # best-ranked first (stable); PoseLib samples uniformly within the "top" subset
        order = (None if mode in ("top", "prior")
                 else np.argsort(-rank[cand], kind="stable"))
        guided = backend
        if config.guided_min_iters is not None and isinstance(backend, PoseLibBackend) \
                and backend.min_iters is None:
            guided = PoseLibBackend(min_iters=config.guided_min_iters)
        est = guided.estimate(x1n[cand], x2n[cand], threshold, prob=prob, max_iters=max_iters,
                              order=order)
        timings["guided"] = _ms(t0)
        model = as_model(est)
        failure = None if est.ok else f"{backend.name} failed: {est.error}"
        if est.ok:
            t1 = time.perf_counter()
            model = refit(model, x1n, x2n, threshold, config)
            timings["refit"] = _ms(t1)
            # not after a prefilter by an independent prior: the ranking was not used
            why = None if mode == "prior" else ordering_uninformative(
                rank, verify(model.E, x1n, x2n, threshold), config)
            if why is not None:
                model, cand, selection = _plain_competes(
                    backend, model, cand, why, mode, x1n, x2n, threshold, rank, prob,
                    max_iters, config)
                timings["compete"] = selection["ms"]
    timings["refine"] = _ms(t0)
    t0 = time.perf_counter()
    E = model.E
    inliers = verify(E, x1n, x2n, threshold) if E is not None and np.all(np.isfinite(E)) \
        else np.zeros(n, bool)
    timings["verify"] = _ms(t0)
    why = failure or rejection(E, inliers, x1n, x2n, config.min_inliers)
    if why is not None:
        return fallback(x1n, x2n, threshold, f"degenerate {name} result: {why}", prob=prob,
                        max_iters=max_iters, focal=focal, probabilities=probabilities,
                        kept=kept, timings=timings, backend=backend, config=config)
    return PipelineResult(E, inliers, probabilities, kept, cand, name, None, timings,
                          R=model.R, t=model.t, selection=selection)


def clean_shortcut(x1n, x2n, threshold, refine, focal, prob, max_iters,
                   config: PipelineConfig) -> PipelineResult | None:
    """The default path's answer without the network where the input is already clean.

    PoseLib runs on all points for ``config.clean_min_iters`` to ``config.clean_max_iters``
    iterations (its dynamic bound ends a clean set's run after tens). If its model, refitted,
    has an inlier ratio of at least ``config.clean_inlier_ratio``, any ranking the network
    could give would lead PoseLib to the same model, so that model is returned. ``None`` when the
    shortcut does not apply (off, another estimator, or too few inliers).
    """
    if config.clean_inlier_ratio is None or refine is None or \
            _backend(refine, focal).name != "POSELIB":
        return None

    t0 = time.perf_counter()
    n = len(x1n)
    est = PoseLibBackend(min_iters=config.clean_min_iters).estimate(
        x1n, x2n, threshold, prob=prob, max_iters=config.clean_max_iters)
    if not est.ok:
        return None
    model = refit(as_model(est), x1n, x2n, threshold, config)
    refine_ms = _ms(t0)
    t1 = time.perf_counter()
    inliers = verify(model.E, x1n, x2n, threshold)
    ratio = float(inliers.mean())
    if ratio < config.clean_inlier_ratio or rejection(model.E, inliers, x1n, x2n,
                                                      config.min_inliers) is not None:
        return None
    timings = {"network": 0.0, "refine": refine_ms, "verify": _ms(t1)}
    selection = {"reason": f"clean input: PoseLib on all points has inlier ratio {ratio:.2f} "
                           f">= {config.clean_inlier_ratio:g}; the network was skipped",
                 "kept": "plain", "ms": refine_ms}
    return PipelineResult(model.E, inliers, inliers.astype(np.float64), np.zeros(0, np.int64),
                          np.arange(n, dtype=np.int64), "POSELIB", None, timings, R=model.R,
                          t=model.t, selection=selection)


def _model_device(model: BCLNet, device) -> torch.device:
    here = next(model.parameters()).device
    if device is None:
        return here
    device = torch.device(device)
    if device.type != here.type or (device.index is not None and device.index != here.index):
        raise ValueError(f"the model is on {here}, device={device}; move it with "
                         f"model.to({str(device)!r}) first")
    return here


def network_subset(n: int, m: int) -> np.ndarray:
    """The ``m`` of ``n`` input indices the network sees when ``n > m``
    (``PipelineConfig.network_max_points``): evenly spaced in the caller's order, so the
    subset is deterministic and spread over whatever order the matcher produced.
    ``(m,)`` int64, increasing."""
    return np.floor(np.arange(m) * (n / m)).astype(np.int64)


def estimate_normalized_batch(model: BCLNet | None, pairs: Sequence[tuple[np.ndarray, np.ndarray]],
                              thresholds: float | Sequence[float], *,
                              refine: Refine = DEFAULT_BACKEND, candidates: str = "auto",
                              prob: float = 0.999, max_iters: int = 1000, device=None,
                              focals: float | Sequence[float] | None = None,
                              batch_size: int = 16, no_model_reason: str | None = None,
                              priors: Sequence[np.ndarray | None] | None = None,
                              qualities: Sequence[np.ndarray | None] | None = None,
                              config: PipelineConfig | None = None) -> list[PipelineResult]:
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
        pairs: ``[(x1n (N_i, 2), x2n (N_i, 2)), ...]`` normalized points.
        thresholds: one normalized threshold, or one per pair.
        refine, candidates, prob, max_iters, device: as in ``estimate_normalized``.
        focals: ``None``, one focal length (pixels) or one per pair (``estimate_normalized``).
        batch_size: most pairs per forward.
        no_model_reason: the ``fallback`` text when ``model`` is ``None``.
        priors: ``None`` or one ``(N_i,)`` bool mask (or ``None``) per pair: matches an
            independent filter accepts (AdaLAM on keypoint frames); where it accepts at least
            ``config.min_candidates``, the estimator sees only those.
        qualities: ``None`` or one finite ``(N_i,)`` matcher confidence (or ``None``) per
            pair (``estimate_normalized``'s ``quality``).
        config: the pipeline's tuning (default ``PipelineConfig()``).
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
    qualities = [None] * len(pairs) if qualities is None else [
        None if q is None else np.asarray(q, np.float64).reshape(-1) for q in qualities]
    if len(qualities) != len(pairs) or any(
            q is not None and (len(q) != len(a) or not np.all(np.isfinite(q)))
            for q, (a, _) in zip(qualities, pairs)):
        raise ValueError("expected one finite match-quality vector of N_i elements (or None) "
                         "per pair")
    config = _DEFAULT_CONFIG if config is None else config
    if not isinstance(config, PipelineConfig):
        raise TypeError(f"config must be a PipelineConfig, got {type(config).__name__}")
    _backend(refine)  # an unknown name fails before any work
    if candidates not in CANDIDATES:
        raise ValueError(f"candidates must be one of {CANDIDATES}, got {candidates!r}")
    results: list[PipelineResult | None] = [None] * len(pairs)
    groups: dict[int, list[int]] = {}
    for i, (a, _) in enumerate(pairs):
        n = len(a)
        if model is None:
            reason = no_model_reason or "no BCLNet model"
            results[i] = fallback(*pairs[i], thresholds[i], reason, prob=prob,
                                  max_iters=max_iters, focal=focals[i], backend=refine,
                                  config=config)
        elif n < model.config.min_correspondences:
            reason = (f"too few correspondences for BCLNet: N={n} < "
                      f"{model.config.min_correspondences}")
            results[i] = fallback(*pairs[i], thresholds[i], reason, prob=prob,
                                  max_iters=max_iters, focal=focals[i], backend=refine,
                                  config=config)
        else:
            short = clean_shortcut(*pairs[i], thresholds[i], refine, focals[i], prob,
                                   max_iters, config) if priors[i] is None else None
            if short is not None:
                results[i] = short
            else:
                m = config.network_max_points
                groups.setdefault(n if m is None else min(n, m), []).append(i)
    if groups:
        dev = _model_device(model, device)
        dtype = next(model.parameters()).dtype  # float32 normally; float64 for exact checks
    for n, idx in groups.items():
        for start in range(0, len(idx), batch_size):
            chunk = idx[start:start + batch_size]
            full = [np.concatenate(pairs[i], axis=1) for i in chunk]
            subsets = [network_subset(len(f), n) if len(f) > n else None for f in full]
            x = torch.from_numpy(np.stack([f if sub is None else f[sub]
                                           for f, sub in zip(full, subsets)]))
            t0 = time.perf_counter()
            with torch.inference_mode(), network_threads(
                    config.threads if dev.type == "cpu" else None):
                out = model(x.to(device=dev, dtype=dtype))
            e_hat = out.E_hat.double().cpu().numpy()
            # network only: the verification of its E; an estimator: the ranking it is
            # guided by (the first solve's scores; the same where the config has no re-solves)
            scores = (out.scores if refine is None else out.guide_scores).double().cpu().numpy()
            kept = out.kept[1].cpu().numpy().astype(np.int64)
            # the E the scores come from: the matches the network did not see get theirs too
            e_rank = (out.E_hat if refine is None else out.E_guide).detach().double().cpu()
            net_ms = _ms(t0) / len(chunk)
            for j, i in enumerate(chunk):
                s_j, k_j, extra = scores[j], kept[j], 0.0
                if subsets[j] is not None:
                    t1 = time.perf_counter()
                    s_j = verification_scores(torch.from_numpy(full[j]).unsqueeze(0),
                                              e_rank[j:j + 1],
                                              model.config.inlier_threshold)[1][0].numpy()
                    k_j = subsets[j][kept[j]]
                    extra = _ms(t1)
                results[i] = finish(*pairs[i], thresholds[i], e_hat[j], s_j, k_j,
                                    net_ms + extra, refine, focals[i], candidates, prob,
                                    max_iters, priors[i], config, quality=qualities[i])
                if subsets[j] is not None:
                    results[i].network_points = len(subsets[j])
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
                        prior: np.ndarray | None = None,
                        config: PipelineConfig | None = None,
                        quality: np.ndarray | None = None) -> PipelineResult:
    """Essential matrix and inlier mask of one pair with BCLNet (see the module docstring).

    Args:
        model: an eval-mode ``BCLNet`` (e.g. ``bclfilter.load_model()``), or ``None``.
        x1n, x2n: ``(N, 2)`` normalized points of image 1 and 2.
        threshold: inlier threshold in normalized units (pixels / focal length).
        refine: ``None`` (network only), a backend name (``bclfilter.robust.BACKENDS``)
            or a backend object.
        candidates: which points the refinement sees: ``"auto"`` (PROSAC: ``"all"``;
            others: ``"kept"``), ``"kept"`` (the network's N/4), ``"verified"`` (probability
            > 0.5, or the kept set when fewer than ``config.min_candidates``), ``"union"`` (kept or
            verified), ``"all"``. PROSAC always samples in order of probability.
        prob, max_iters: passed to the refinement and the fallback.
        device: where the network runs; must be the model's device (default).
        focal: the (mean) focal length in pixels the points were normalized with. When given,
            OpenCV estimators run in a pixel-scaled frame (``OpenCVBackend(focal=)``), where
            OpenCV 5's USAC behaves as on pixel input; ``None``: on the normalized points.
        no_model_reason: the ``fallback`` text when ``model`` is ``None``.
        prior: optional ``(N,)`` bool, the matches an independent filter accepts (AdaLAM on
            keypoint frames, ``bclfilter.pipeline.prior``).
        config: the pipeline's tuning (default ``PipelineConfig()``).
        quality: optional ``(N,)`` the matcher's own confidence per match, higher is better
            (``-`` Lowe's ratio, LightGlue's score): the estimator samples all points in the
            order of the mean of its rank and the network's (``refine.blend_ranks``).
    Returns:
        ``PipelineResult``.
    """
    return estimate_normalized_batch(model, [(x1n, x2n)], threshold, refine=refine,
                                     candidates=candidates, prob=prob, max_iters=max_iters,
                                     device=device, focals=focal,
                                     no_model_reason=no_model_reason,
                                     priors=None if prior is None else [prior],
                                     config=config,
                                     qualities=None if quality is None else [quality])[0]
