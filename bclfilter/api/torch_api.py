"""A torch-native, batched entry point: tensors in, tensors out, on the input's device.

    out = bclfilter.find_essential_torch(kpts1, kpts2, K1, K2)             # (B, N, 2), (B, 3, 3)
    out["E"], out["inliers"], out["probabilities"]                         # (B, 3, 3), (B, N) ...
    out = bclfilter.find_essential_torch(kpts1, kpts2, K1, K2, mask=valid) # padded batch

* ``refine=None`` (default) is the paper's network-only path and differentiable end to end:
  pixels -> ``K^-1`` (``bclfilter.geometry.normalize_correspondences``) -> BCLNet -> weighted
  eight-point -> projection onto the essential manifold (SVD). Gradients reach the keypoints,
  the intrinsics and the network's weights (where the eight-point's two smallest eigenvalues
  and E's two largest singular values are distinct, as for any SVD-based estimator).
* ``refine="magsac"`` (or any backend name of ``find_essential_bcl``) runs the same robust
  estimator as the numpy API on the network's kept points, and ``cv2.recoverPose`` on the
  final inliers; ``E``, ``inliers``, ``R``, ``t`` then carry no gradient (``probabilities``
  still do).
* Padded batches: ``mask (B, N)`` marks the valid correspondences. The network sees only the
  valid ones of each pair (its k-NN graphs, pooling and top-k would change with padding):
  pairs are grouped by their number of valid points, each group is one forward, and the
  results are scattered back into ``(B, N)`` (padding: probability 0, never an inlier).
* The same rules as the numpy API otherwise (``bclfilter.api.core``): the threshold is in pixels
  and becomes ``threshold / f`` with ``f`` the mean of both cameras' ``fx, fy``; an inlier has
  a squared Sampson distance ``<= (threshold / f) ** 2``; a pair with fewer valid points than
  the network accepts (32), without weights, or with a degenerate network result falls back
  to the named estimator (``bclfilter.pipeline.config.DEFAULT_BACKEND`` without one) on its
  valid points, reported in ``out["fallback"]`` and by a
  ``BCLFilterWarning``. With a float64 model (``model.double()``) every pair's result equals
  ``find_essential_bcl(..., refine=refine)`` on that pair alone (tested).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch

from bclfilter.api import checks
from bclfilter.geometry import (
    essential_projection,
    normalize_correspondences,
    recover_pose,
    sampson_distance,
)
from bclfilter.model import BCLNet
from bclfilter.pipeline.acceptance import degeneracy, finalize, rejection
from bclfilter.pipeline.config import PipelineConfig
from bclfilter.pipeline.core import fallback as pipeline_fallback
from bclfilter.pipeline.core import finish

_CONFIG = PipelineConfig()

__all__ = ["find_essential_torch"]

_MODELS: dict[tuple, Any] = {}


def _default_model():
    """The shipped / ``$BCLFILTER_WEIGHTS`` model (cached), or ``(None, reason)``."""
    from bclfilter.weights import WeightsError, default_weights_path, load_model

    path = default_weights_path()
    key = (str(path), path.is_file() and path.stat().st_mtime)
    if key not in _MODELS:
        _MODELS.clear()
        try:
            _MODELS[key] = (load_model(path), None)
        except WeightsError as exc:
            _MODELS[key] = (None, f"no trained BCLNet weights ({exc}); a robust estimator "
                                  f"on all points instead")
    return _MODELS[key]


def _check_tensor(name: str, value, shapes: str, last: tuple, batched_ndim: int):
    """A float tensor of ``batched_ndim`` dims (or one fewer: unbatched) ending in ``last``;
    returned with a leading batch dim."""
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape {shapes}, got "
                        f"{type(value).__name__} (find_essential_bcl takes numpy arrays)")
    if not value.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {value.dtype}")
    if value.ndim not in (batched_ndim - 1, batched_ndim) or \
            tuple(value.shape[value.ndim - len(last):]) != last:
        raise ValueError(f"{name} must have shape {shapes}, got {tuple(value.shape)}")
    return value if value.ndim == batched_ndim else value.unsqueeze(0)


def find_essential_torch(kpts1: torch.Tensor, kpts2: torch.Tensor, K1: torch.Tensor,
                         K2: torch.Tensor | None = None, *, mask: torch.Tensor | None = None,
                         threshold: float = 1.0, refine: str | None = None,
                         model: Any = None, prob: float = 0.999, max_iters: int = 1000
                         ) -> dict[str, Any]:
    """Essential matrices of a batch of pairs with BCLNet, in torch.

    Args:
        kpts1, kpts2: ``(B, N, 2)`` or ``(N, 2)`` pixel coordinates, floating point, any
            device (both on the same one).
        K1, K2: ``(B, 3, 3)`` or ``(3, 3)`` camera matrices (``K2`` defaults to ``K1``); a
            ``(3, 3)`` one is used for every pair.
        mask: optional ``(B, N)`` (or ``(N,)``) bool: the valid correspondences of a padded
            batch; default all valid.
        threshold: inlier threshold in pixels.
        refine: ``None`` (network only, differentiable) or a robust estimator name
            (``"magsac"``, ``"prosac"``, ``"ransac"``, ``"lmeds"``, ``"poselib"``, ...).
        model: a ``BCLNet`` (eval mode; it runs in its own dtype, float64 for exact checks;
            the geometry around it runs in float64) or what ``bclfilter.export.load_exported``
            returns; default the shipped weights.
        prob, max_iters: for the robust estimator (refinement and fallback).

    Returns:
        A dict of tensors on ``kpts1``'s device, floats in ``kpts1``'s dtype (the leading
        ``B`` dropped for ``(N, 2)`` input):

        * ``E`` ``(B, 3, 3)``: unit Frobenius norm, ``x2^T E x1 = 0``; NaN for a pair where
          even the fallback found none;
        * ``probabilities`` ``(B, N)``: BCLNet's verification score in ``[0, 1]`` (0 for
          padding; the 0/1 fallback mask where the network did not run);
        * ``inliers`` ``(B, N)`` bool: squared Sampson distance ``<= (threshold / f) ** 2``;
        * ``kept`` ``(B, N2)`` int64: indices into the input of the points the network kept
          for its eight-point (``-1`` where a pair had fewer);
        * ``R`` ``(B, 3, 3)``, ``t`` ``(B, 3)``: ``X2 = R X1 + t``, unit ``t``, from
          ``cv2.recoverPose`` on the final inliers (no gradient; NaN where no pose was found);
        * ``fallback``: list of ``B`` reasons (``None`` where the requested path ran);
          ``backend``: list of ``B`` names (one reason / name for ``(N, 2)`` input).

    Raises:
        TypeError: non-tensor or non-float input. ValueError: shapes that do not fit, a
        ``mask`` of the wrong shape or dtype, a non-positive threshold, an unknown ``refine``.
    """
    p1 = _check_tensor("kpts1", kpts1, "(B, N, 2) or (N, 2)", (2,), 3)
    p2 = _check_tensor("kpts2", kpts2, "(B, N, 2) or (N, 2)", (2,), 3)
    batched = kpts1.ndim == 3
    if p1.shape != p2.shape:
        raise ValueError(f"kpts1 and kpts2 must have the same shape, got {tuple(kpts1.shape)} "
                         f"and {tuple(kpts2.shape)}")
    if p1.device != p2.device:
        raise ValueError(f"kpts1 and kpts2 must be on one device, got {p1.device} and "
                         f"{p2.device}")
    b, n = p1.shape[:2]
    Ks = []
    for name, K in (("K1", K1), ("K2", K1 if K2 is None else K2)):
        K = _check_tensor(name, K, "(B, 3, 3) or (3, 3)", (3, 3), 3)
        if K.shape[0] not in (1, b):
            raise ValueError(f"{name} must hold one camera or B = {b}, got {tuple(K.shape)}")
        Ks.append(K.to(p1.device).expand(b, 3, 3))
    if mask is None:
        valid = torch.ones(b, n, dtype=torch.bool, device=p1.device)
    else:
        if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool:
            raise TypeError(f"mask must be a bool tensor of shape (B, N) = {(b, n)}, got "
                            f"{type(mask).__name__} {getattr(mask, 'dtype', '')}")
        valid = mask if mask.ndim == 2 else mask.unsqueeze(0)
        if tuple(valid.shape) != (b, n):
            raise ValueError(f"mask must have shape (B, N) = {(b, n)}, got {tuple(mask.shape)}")
        valid = valid.to(p1.device)
    thr = checks.positive("threshold", threshold)
    prob = checks.positive("prob", prob, below_one=True)
    max_iters = checks.positive("maxIters", max_iters, integer=True)
    name = None if refine is None else checks.backend_name(refine, "refine")
    if not (torch.isfinite(p1) | ~valid[..., None]).all() or \
            not (torch.isfinite(p2) | ~valid[..., None]).all():
        raise ValueError("kpts1 and kpts2 must be finite at the valid (mask) points")

    no_model = None
    if model is None:
        model, no_model = _default_model()
    elif not isinstance(model, BCLNet) and not hasattr(model, "exported_format"):
        raise TypeError(f"model must be a BCLNet or bclfilter.export.load_exported(...), got "
                        f"{type(model).__name__}")
    elif getattr(model, "training", False):
        raise ValueError("model is in training mode; call model.eval() first")
    if model is not None:
        param = next(model.parameters())
        dev, dtype = param.device, param.dtype
    else:
        dev, dtype = p1.device, torch.float64
    # Normalize on the model's device in float64 (as the numpy API does; the network gets its
    # own dtype, the refinement and the verification the float64 points); casts and copies
    # are differentiable.
    f64 = torch.float64 if dev.type != "mps" else torch.float32  # MPS has no float64
    Kd = [K.to(dev, f64) for K in Ks]
    x = normalize_correspondences(p1.to(dev, f64), p2.to(dev, f64), *Kd)       # (B, N, 4)
    focal = torch.stack([Kd[0][:, 0, 0], Kd[0][:, 1, 1], Kd[1][:, 0, 0], Kd[1][:, 1, 1]],
                        -1).abs().mean(-1)                                        # (B,)
    thr_n = thr / focal                                                           # (B,)

    counts = valid.sum(1).tolist()
    E = torch.full((b, 3, 3), float("nan"), dtype=f64, device=dev)
    probs = torch.zeros(b, n, dtype=f64, device=dev)
    inl = torch.zeros(b, n, dtype=torch.bool, device=dev)
    R = torch.full((b, 3, 3), float("nan"), dtype=torch.float64)
    t = torch.full((b, 3), float("nan"), dtype=torch.float64)
    n2 = 0
    kept_rows: list = [None] * b
    fallback: list = [None] * b
    degenerate: list = [None] * b
    backend: list = [None] * b
    groups: dict[int, list[int]] = {}
    n_min = model.config.min_correspondences if model is not None else math.inf
    for i, c in enumerate(counts):
        if model is None:
            fallback[i] = no_model
        elif c < n_min:
            fallback[i] = f"too few correspondences for BCLNet: N={c} < {n_min}"
        else:
            groups.setdefault(c, []).append(i)

    idx_of = [torch.nonzero(valid[i].to(dev)).squeeze(1) for i in range(b)]
    for c, members in groups.items():
        xs = torch.stack([x[i].index_select(0, idx_of[i]) for i in members])     # (G, c, 4)
        out = model(xs.to(dtype))
        for j, i in enumerate(members):
            sel = idx_of[i]
            kept_rows[i] = sel[out.kept[1][j]]
            n2 = max(n2, len(kept_rows[i]))
            # as the numpy API: the ranking of a guided estimator is the first solve's scores
            scores = (out.scores if name is None else out.guide_scores)[j].to(f64).clamp(0.0, 1.0)
            xn = xs[j].detach().double().cpu().numpy()
            if name is None:
                e_hat = out.E_hat[j].to(f64)
                why = "non-finite network E_hat"
                if bool(torch.isfinite(e_hat).all()):
                    e = essential_projection(e_hat)          # differentiable
                    ok = sampson_distance(xs[j][None], e[None])[0] <= thr_n[i] ** 2
                    why = rejection(e.detach().cpu().numpy(), ok.cpu().numpy(), xn[:, :2],
                                    xn[:, 2:], _CONFIG.min_inliers)
                if why is None:
                    E[i] = e
                    probs[i] = probs[i].index_put((sel,), scores)
                    inl[i] = inl[i].index_put((sel,), ok)
                    backend[i] = "BCLNET"
                    degenerate[i] = degeneracy(xn[:, :2], xn[:, 2:], ok.cpu().numpy(),
                                               float(thr_n[i].detach()))
                    _pose_into(R, t, i, e.detach(), xs[j], ok)
                    continue
                fallback[i] = f"degenerate BCLNET result: {why}"

            r = _numpy_finish(xn, thr_n[i], out, j, name, float(focal[i]), prob, max_iters,
                              fallback[i])
            degenerate[i] = _store(i, r, sel, xn, float(thr_n[i]), scores, E, probs, inl, R,
                                   t, backend, fallback)
    for i in range(b):
        if fallback[i] is not None and backend[i] is None:  # the network did not run
            sel = idx_of[i]
            xi = x[i].index_select(0, sel).detach().double().cpu().numpy()
            r = pipeline_fallback(xi[:, :2], xi[:, 2:], float(thr_n[i]), fallback[i],
                                  prob=prob, max_iters=max_iters, focal=float(focal[i]),
                                  backend=name)
            degenerate[i] = _store(i, r, sel, xi, float(thr_n[i]), None, E, probs, inl, R, t,
                                   backend, fallback)
    kept = torch.full((b, n2), -1, dtype=torch.long, device=dev)
    for i, k in enumerate(kept_rows):
        if k is not None:
            kept[i, :len(k)] = k
    for i, why in enumerate(fallback):
        if why is not None:
            warnings.warn(f"bclfilter: pair {i}: {why}", checks.BCLFilterWarning,
                          stacklevel=checks.caller_stacklevel())
    for i, why in enumerate(degenerate):
        if why is not None:
            warnings.warn(f"bclfilter: pair {i}: degenerate data, the essential matrix is not "
                          f"determined: {why}", checks.BCLFilterWarning,
                          stacklevel=checks.caller_stacklevel())

    home, dt = p1.device, p1.dtype
    res: dict[str, Any] = {"E": E.to(home, dt), "probabilities": probs.to(home, dt),
                           "inliers": inl.to(home), "kept": kept.to(home),
                           "fallback": fallback, "backend": backend,
                           "degenerate": degenerate}
    res["R"], res["t"] = R.to(home, dt), t.to(home, dt)
    if not batched:
        res = {k: v[0] for k, v in res.items()}
    return res


def _numpy_finish(xn, thr_n, out, j, name, focal, prob, max_iters, reason):
    """Refinement (or the network-only path's fallback) of one pair, exactly as the numpy API
    (``bclfilter.pipeline.core``) does it."""
    scores = (out.scores if name is None else out.guide_scores)[j].detach().double().cpu().numpy()
    kept = out.kept[1][j].detach().cpu().numpy().astype(np.int64)
    if name is None:  # the network-only result was degenerate
        return pipeline_fallback(xn[:, :2], xn[:, 2:], float(thr_n), reason, prob=prob,
                                 max_iters=max_iters, focal=focal,
                                 probabilities=np.clip(scores, 0.0, 1.0), kept=kept,
                                 backend=name)
    e_hat = out.E_hat[j].detach().double().cpu().numpy()
    return finish(xn[:, :2], xn[:, 2:], float(thr_n), e_hat, scores, kept, 0.0, name, focal,
                  "auto", prob, max_iters)


def _store(i, r, sel, xn, thr_n, scores, E, probs, inl, R, t, backend, fallback):
    """Write pair ``i``'s numpy ``PipelineResult`` into the batch tensors (at its valid
    points ``sel``), with ``cv2.recoverPose`` on its final inliers; returns why the data are
    degenerate (``pipeline.acceptance.finalize``), or ``None``."""
    dev, dtype = E.device, E.dtype
    backend[i] = r.backend
    if r.fallback is not None:
        fallback[i] = r.fallback
    # the network's (differentiable) scores where it ran, else the pipeline's 0/1 mask
    p = scores if scores is not None else torch.as_tensor(r.probabilities, dtype=dtype,
                                                          device=dev)
    probs[i] = probs[i].index_put((sel,), p)
    inl[i] = inl[i].index_put((sel,), torch.as_tensor(r.inliers, device=dev))
    if r.E is None:
        return None
    # as the numpy API: every returned E is essential, and the mask is the test under it
    Ei, r.inliers, why = finalize(r.E, r.inliers, xn[:, :2], xn[:, 2:], thr_n)
    inl[i] = inl[i].index_put((sel,), torch.as_tensor(r.inliers, device=dev))
    E[i] = torch.as_tensor(Ei, dtype=dtype, device=dev)
    if r.inliers.sum() >= _CONFIG.min_inliers:
        Rm, tv, _, _ = recover_pose(Ei, xn[:, :2], xn[:, 2:], mask=r.inliers)
        R[i], t[i] = torch.from_numpy(Rm), torch.from_numpy(tv)
    return why


def _pose_into(R, t, i, E, x, inliers) -> None:
    """``cv2.recoverPose`` (cheirality) of pair ``i`` on its final inliers, into ``R``, ``t``
    (no gradient: OpenCV)."""
    xn = x.detach().double().cpu().numpy()
    Rm, tv, _, _ = recover_pose(E.double().cpu().numpy(), xn[:, :2], xn[:, 2:],
                                mask=inliers.cpu().numpy())
    R[i], t[i] = torch.from_numpy(Rm), torch.from_numpy(tv)
