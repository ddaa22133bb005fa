"""The user surface: an OpenCV-shaped ``find_essential_bcl``, ``filter_matches`` and ``BCLFilter``.

    E, mask = bclfilter.find_essential_bcl(pts1, pts2, K)            # like cv2.findEssentialMat
    _, R, t, _ = cv2.recoverPose(E, pts1, pts2, cameraMatrix=K, mask=mask)

    good = bclfilter.filter_matches(kp1, kp2, matches, K1, K2)       # cv2.KeyPoint / DMatch in,
                                                                     # the same types out
    bcl = bclfilter.BCLFilter()            # model loaded once, on device "auto"
    results = bcl.find_essential_batch([(p1, p2, K1, K2), ...])      # one forward per N

Decisions (the OpenCV documentation is silent on a learned filter, so these are ours):

* ``threshold`` is in PIXELS, as in OpenCV, and becomes ``threshold / f`` in normalized
  coordinates with ``f`` the mean of ``fx, fy`` of both cameras (what OpenCV does in its
  two-camera overload). A point is an inlier iff its squared Sampson distance in normalized
  coordinates is ``<= (threshold / f) ** 2``, over ALL input points, whichever estimator
  produced ``E`` (see ``bclfilter.pipeline.core``).
* ``method`` keeps OpenCV's meaning when named: ``cv2.RANSAC``, ``cv2.LMEDS``, the
  ``cv2.USAC_*`` flags (``USAC_PARALLEL`` too) run that estimator on the network-guided
  candidates (the ``N/4`` points the network keeps, at least ``min(N, config.min_kept)``;
  all points in the network's order for ``cv2.USAC_PROSAC`` and for small ``N``), then the
  final refit on all points. OpenCV
  estimators run in a pixel-scaled frame (``f * x``, ``K = diag(f, f, 1)``), where OpenCV 5's
  USAC behaves as on pixel input. Not naming a method gets the measured best default: PoseLib's
  LO-RANSAC on the network's best-ranked points, the refit on all points, and a plain PoseLib
  run competing where the ranking looks uninformative (``bclfilter.pipeline.core``);
  ``info["R"]``, ``info["t"]`` hold the pose. ``refine=None`` is the paper's network-only
  path (E from the network's weighted eight-point); ``refine="poselib"`` etc. names a backend
  directly and must agree with ``method`` if both are given.
* ``filter_matches`` with ``cv2.KeyPoint`` lists and ``DMatch`` (or ``knnMatch``) matches also
  uses each keypoint's scale and orientation and the match distances: kornia's AdaLAM
  (``bclfilter.pipeline.prior``) prefilters the matches the estimator sees; ``info["prior"]``
  says so.
* Without trained weights every call warns and falls back to the named method (PoseLib when
  none) on all points; ``info["fallback"]`` says why. The same fallback, with the same
  warning, covers fewer than ``model.config.min_correspondences`` (32) points and a
  degenerate network result.
* ``E`` is always one ``(3, 3)`` float64 solution (OpenCV may stack several as ``(3k, 3)``),
  projected onto the essential manifold (singular values ``(1, 1, 0) / sqrt 2``, unit
  Frobenius norm) whichever estimator made it, and ``mask`` (``(N, 1)`` uint8 of 0/1) is the
  inlier test under that projected ``E``. If even the fallback finds no model, ``E`` is
  ``None`` and ``mask`` all zeros (with a warning).
* Degenerate data (one image's inliers at one location or on a line, or all inliers fitting a
  rotation: the same view twice, pure rotation) gives the result WITH a ``BCLFilterWarning``
  and ``info["degenerate"]`` saying why (``None`` otherwise): ``E`` is not determined there.
* Bad input raises ``ValueError`` (shapes, sizes, values) or ``TypeError`` (types), naming
  what was expected and what was given. Fewer than 5 points raise in ``find_essential_bcl``
  (as OpenCV does); ``filter_matches`` returns an empty result for them (a filter that can
  verify nothing keeps nothing), with the reason in ``info["fallback"]``.
"""

from __future__ import annotations

import inspect
import math
import numbers
import os
import warnings
from typing import Any, Dict, Literal, Optional, Sequence, Tuple, overload

import cv2
import numpy as np
import torch

from bclfilter.api import checks as _checks
from bclfilter.api.checks import BCLFilterWarning
from bclfilter.api.inputs import is_laf, is_matcher_output, laf_centers, split_matcher_output
from bclfilter.devices import resolve_device
from bclfilter.model import BCLNet
from bclfilter.model.precision import check_precision
from bclfilter.pipeline.acceptance import finalize
from bclfilter.pipeline.config import CANDIDATES, DEFAULT_BACKEND, PipelineConfig
from bclfilter.pipeline.core import PipelineResult, estimate_normalized_batch
from bclfilter.pipeline.prior import image_size_from_K, keypoint_prior
from bclfilter.robust import OpenCVBackend
from bclfilter.weights import (
    ENV_VAR,
    WeightsError,
    default_weights_path,
    load_model,
    resolve_weights,
)

__all__ = ["BCLFilter", "BCLFilterWarning", "filter_matches", "find_essential_bcl",
           "intrinsics_from_image_size"]


_UNSET: Any = type("_Unset", (), {"__repr__": lambda self: "<unset>"})()


def _resolve_refine(method, refine):
    """What refines the network's estimate: ``None``, a backend name or a backend object."""
    if refine is None or refine is False:
        if method is not _UNSET:
            _checks.backend_name(method, "method")  # still reject nonsense
        return None
    if hasattr(refine, "estimate"):
        return refine
    if isinstance(refine, str) and refine == "method":
        # no method named: the measured best default (PoseLib in the network's order)
        return DEFAULT_BACKEND if method is _UNSET else _checks.backend_name(method, "method")
    name = _checks.backend_name(refine, "refine")
    if method is not _UNSET and _checks.backend_name(method, "method") != name:
        raise ValueError(f"method={method!r} ({_checks.backend_name(method, 'method')}) and "
                         f"refine={refine!r} ({name}) disagree; give one of them")
    return name


def intrinsics_from_image_size(width: int, height: int, fov_deg: float | None = None
                               ) -> np.ndarray:
    """An APPROXIMATE camera matrix for an image of unknown calibration.

    The principal point is the image centre ``((w - 1) / 2, (h - 1) / 2)`` and the focal length
    ``f = 1.2 * max(w, h)`` (COLMAP's prior, a horizontal field of view of about 45 degrees
    on the long side), or ``f = max(w, h) / 2 / tan(fov_deg / 2)`` when ``fov_deg`` is given.
    A wrong focal length biases the essential matrix and the pixel threshold: calibrate
    (``cv2.calibrateCamera``) or read EXIF where you can.

    Args:
        width, height: image size in pixels.
        fov_deg: field of view across ``max(width, height)`` in degrees, in ``(0, 180)``.
    Returns:
        ``(3, 3)`` float64 ``K``.
    """
    w = _checks.positive("width", width)
    h = _checks.positive("height", height)
    if fov_deg is None:
        f = 1.2 * max(w, h)
    else:
        fov = _checks.positive("fov_deg", fov_deg)
        if fov >= 180:
            raise ValueError(f"fov_deg must lie in (0, 180), got {fov_deg!r}")
        f = max(w, h) / 2.0 / math.tan(math.radians(fov) / 2.0)
    if not math.isfinite(f) or not math.isfinite(w * h):
        raise ValueError(f"width={width!r}, height={height!r}, fov_deg={fov_deg!r} give a "
                         f"non-finite focal length {f!r}")
    return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


class _UsacParamsBackend(OpenCVBackend):
    """Refinement with a caller's ``cv2.UsacParams`` (OpenCV's fourth overload) for one pair
    whose mean focal length is ``focal``, in the pipeline's pixel frame; ``params.threshold``
    is replaced per call, the other fields are used as given."""

    def __init__(self, params, focal: float):
        self.params = params
        self.focal = float(focal)
        self.name = "USAC_PARAMS"

    def _samples_in_order(self) -> bool:
        return self.params.sampler == cv2.SAMPLING_PROSAC

    def _find(self, p1, p2, K, threshold_px, prob, max_iters):
        q = cv2.UsacParams()
        for key in ("confidence", "final_polisher", "final_polisher_iterations", "isParallel",
                    "loIterations", "loMethod", "loSampleSize", "maxIterations",
                    "neighborsSearch", "randomGeneratorState", "sampler", "score"):
            setattr(q, key, getattr(self.params, key))
        q.threshold = threshold_px
        zero = np.zeros(5)
        return cv2.findEssentialMat(p1, p2, K, K, zero, zero, q)


# ----------------------------------------------------------------------------------------------
# BCLFilter
# ----------------------------------------------------------------------------------------------


class BCLFilter:
    """BCLNet kept on one device, with the OpenCV-shaped calls for one pair and many.

    Args:
        model: an eval-mode ``BCLNet``; default: ``load_model(weights)``.
        weights: weights file for the default model (default: ``$BCLFILTER_WEIGHTS`` or the
            shipped file). An explicitly given file must load; a missing DEFAULT file makes
            the filter fall back to USAC_MAGSAC with a ``BCLFilterWarning`` per call site.
        device: where the network runs: a given ``model`` stays where it is unless told; a
            loaded one goes to ``"auto"`` by default (CUDA, then MPS, then CPU:
            ``bclfilter.devices.resolve_device``). A device this machine lacks: ``ValueError``.
        refine: default refinement: ``"method"`` (the backend ``method`` names, USAC_MAGSAC
            unless told), ``None`` (network only), or a backend name.
        candidates: which points the refinement sees (``bclfilter.pipeline.core``): ``"auto"``,
            ``"kept"``, ``"verified"``, ``"union"``, ``"all"``.
        batch_size: most pairs per network forward in ``*_batch`` calls.
        precision: ``None`` (keep the model's setting; ``"auto"`` for a loaded model),
            ``"auto"``, ``"bf16"`` or ``"fp32"``: ``BCLNet.set_precision``, applied in place
            to a given model.
        config: the pipeline's tuning, a ``bclfilter.pipeline.PipelineConfig`` (default: the
            measured defaults).

    Attributes:
        model: the ``BCLNet`` or ``None``; ``weights``: what was loaded (a path, or a note);
        no_model_reason: why there is no model, else ``None``.
    """

    def __init__(self, model: BCLNet | None = None, *, weights: str | os.PathLike | None = None,
                 device: str | torch.device | None = None, refine="method",
                 candidates: str = "auto", batch_size: int = 16, precision: str | None = None,
                 config: PipelineConfig | None = None):
        if config is not None and not isinstance(config, PipelineConfig):
            raise TypeError(f"config must be a bclfilter.pipeline.PipelineConfig, got "
                            f"{type(config).__name__}")
        self.config = config or PipelineConfig()
        if precision is not None:
            check_precision(precision)
        if candidates not in CANDIDATES:
            raise ValueError(f"candidates must be one of {CANDIDATES}, got {candidates!r}")
        _resolve_refine(_UNSET, refine)
        self.refine = refine
        self.candidates = candidates
        self.batch_size = int(_checks.positive("batch_size", batch_size, integer=True))
        self.no_model_reason: str | None = None
        if model is not None:
            if not isinstance(model, BCLNet) and not hasattr(model, "exported_format"):
                raise TypeError(f"model must be a bclfilter BCLNet or "
                                f"bclfilter.export.load_exported"
                                f"(...), got {type(model).__name__}")
            if model.training:
                raise ValueError("model is in training mode (BatchNorm would use batch "
                                 "statistics); call model.eval() first")
            _checks.finite_model(model)
            if device is not None:
                model = model.to(resolve_device(device))  # in place, as nn.Module.to does
            if precision is not None:
                model.set_precision(precision)
            self.model, self.weights = model, "given model"
        elif weights is not None:
            self.model = load_model(weights, device=device or "auto",
                                    precision=precision or "auto")
            self.weights = str(resolve_weights(weights))  # a shipped name -> its file
        else:
            path = default_weights_path()
            try:
                self.model, self.weights = load_model(path, device=device or "auto",
                                                      precision=precision or "auto"), str(path)
            except WeightsError as exc:
                # One rule: weights the user named ($BCLFILTER_WEIGHTS) or a shipped file that
                # is there but bad must load; only an install without the file falls back.
                if os.environ.get(ENV_VAR) or os.path.lexists(path):
                    raise
                self.model, self.weights = None, None
                self.no_model_reason = (f"no trained BCLNet weights ({exc}); the named (or "
                                        f"default PoseLib) estimator on all points instead")
        self.device = next(self.model.parameters()).device if self.model is not None else None

    def __repr__(self) -> str:
        where = f"on {self.device}" if self.model is not None else "WITHOUT a model (fallback)"
        return f"BCLFilter({self.weights or 'no weights'} {where}, refine={self.refine!r})"

    # -- core --------------------------------------------------------------------------------

    def _run(self, prepared: list[dict], refine, prob: float, max_iters: int, priors=None,
             qualities=None) -> list[PipelineResult]:
        results = estimate_normalized_batch(
            self.model, [(p["x1n"], p["x2n"]) for p in prepared],
            [p["threshold_n"] for p in prepared], refine=refine, candidates=self.candidates,
            prob=prob, max_iters=max_iters, focals=[p["focal"] for p in prepared],
            batch_size=self.batch_size,
            no_model_reason=self.no_model_reason, priors=priors, config=self.config,
            qualities=qualities)
        if self.model is None:
            warnings.warn(f"bclfilter: {self.no_model_reason}", BCLFilterWarning,
                          stacklevel=_checks.caller_stacklevel())
        for r, p in zip(results, prepared):
            p["degenerate"] = None
            if r.E is None:
                warnings.warn(f"bclfilter: no essential matrix found ({r.fallback})",
                              BCLFilterWarning, stacklevel=_checks.caller_stacklevel())
                continue
            if r.fallback is not None and self.model is not None:
                warnings.warn(f"bclfilter: fallback to {r.backend} on all points: {r.fallback}",
                              BCLFilterWarning, stacklevel=_checks.caller_stacklevel())
            # Every returned E is essential (singular values (1, 1, 0) / sqrt 2), whichever
            # estimator made it; the mask is recomputed so that it agrees with this E.
            r.E, r.inliers, p["degenerate"] = finalize(r.E, r.inliers, p["x1n"], p["x2n"],
                                                       p["threshold_n"])
            if p["degenerate"]:
                warnings.warn(f"bclfilter: degenerate data, the essential matrix is not "
                              f"determined: {p['degenerate']}", BCLFilterWarning,
                              stacklevel=_checks.caller_stacklevel())
        return results

    def _info(self, r: PipelineResult, prep: dict) -> dict:
        return {"R": r.R, "t": r.t, "selection": r.selection,
                "probabilities": r.probabilities, "kept": r.kept, "candidates": r.candidates,
                "num_inliers": r.num_inliers, "backend": r.backend, "fallback": r.fallback,
                "timings": r.timings, "threshold_normalized": prep["threshold_n"],
                "focal_mean": prep["focal"], "weights": self.weights,
                "degenerate": prep.get("degenerate"), "network_points": r.network_points}

    @staticmethod
    def _prepare(points1, points2, K1, K2, dist1, dist2, threshold, n_min: int = 5) -> dict:
        p1, p2 = _checks.point_pair(points1, points2, n_min)
        K1 = _checks.camera_matrix("cameraMatrix1" if K2 is not None else "cameraMatrix", K1)
        K2 = _checks.camera_matrix("cameraMatrix2", K2) if K2 is not None else K1
        d1 = _checks.dist_coeffs("distCoeffs1", dist1)
        d2 = _checks.dist_coeffs("distCoeffs2", dist2)
        thr = _checks.positive("threshold", threshold)
        f = _checks.mean_focal(K1, K2)
        return {"x1n": _checks.normalized_points("points1", _checks.normalize_pixels(p1, K1, d1)),
                "x2n": _checks.normalized_points("points2", _checks.normalize_pixels(p2, K2, d2)),
                "threshold_n": thr / f, "focal": f, "n": len(p1)}

    @staticmethod
    def _outputs(r: PipelineResult, n: int, mask_out=None):
        mask = r.inliers.astype(np.uint8).reshape(n, 1)
        if mask_out is not None:
            mask_out[...] = mask.reshape(mask_out.shape)
            mask = mask_out
        return (None if r.E is None else r.E.copy()), mask

    # -- one pair, many pairs ------------------------------------------------------------------

    def find_essential(self, points1, points2, K1, K2=None, *, distCoeffs1=None,
                       distCoeffs2=None, method=_UNSET, threshold: float = 1.0,
                       prob: float = 0.999, maxIters: int = 1000, refine=_UNSET,
                       scores=None, return_info: bool = False):
        """``cv2.findEssentialMat`` for one pair with this filter's model.

        Args:
            points1, points2: ``(N, 2)`` or ``(N, 1, 2)`` pixel coordinates, ``N >= 5``.
            K1: ``(3, 3)`` camera matrix of image 1 (and of image 2 if ``K2`` is ``None``).
            K2: ``(3, 3)`` camera matrix of image 2.
            distCoeffs1, distCoeffs2: OpenCV distortion coefficients, undone before the
                network (``cv2.undistortPoints``).
            method, refine: the refinement (module docstring); ``refine`` defaults to the
                filter's.
            threshold: pixels. prob, maxIters: for the robust estimator.
            scores: optional ``(N,)`` the matcher's confidence per match, higher is better
                (``-`` Lowe's ratio, a LightGlue score): PoseLib then samples all points in
                the order of its rank blended with the network's (``docs/decisions.md``).
            return_info: also return the info dict.
        Returns:
            ``(E (3, 3) float64, mask (N, 1) uint8)``, plus ``info`` if ``return_info``.
        """
        return self.find_essential_batch([(points1, points2, K1, K2)], distCoeffs1=distCoeffs1,
                                         distCoeffs2=distCoeffs2, method=method,
                                         threshold=threshold, prob=prob, maxIters=maxIters,
                                         refine=refine, return_info=return_info,
                                         scores=None if scores is None else [scores])[0]

    __call__ = find_essential

    def find_essential_batch(self, pairs: Sequence[tuple], *, distCoeffs1=None,
                             distCoeffs2=None, method=_UNSET, threshold: float = 1.0,
                             prob: float = 0.999, maxIters: int = 1000, refine=_UNSET,
                             return_info: bool = False, scores=None) -> list:
        """``find_essential`` for many pairs; the network runs once per group of equal ``N``.

        Args:
            pairs: ``[(points1, points2, K1), ...]`` or ``[(points1, points2, K1, K2), ...]``.
            scores: ``None`` or one ``(N_i,)`` confidence array (or ``None``) per pair.
            the rest: as ``find_essential``, the same for every pair.
        Returns:
            One ``(E, mask)`` (or ``(E, mask, info)``) per pair, equal to the per-pair call's
            (up to float32 rounding of batched kernels, see ``bclfilter.pipeline.core``).
        """
        chosen = _resolve_refine(method, self.refine if refine is _UNSET else refine)
        return self._estimate(pairs, distCoeffs1, distCoeffs2, chosen, threshold, prob, maxIters,
                              return_info, scores=scores)

    def _estimate(self, pairs, distCoeffs1, distCoeffs2, chosen, threshold, prob, maxIters,
                  return_info, _mask=None, scores=None) -> list:
        prob = _checks.positive("prob", prob, below_one=True)
        max_iters = _checks.max_iters(maxIters)
        prepared = []
        for i, pair in enumerate(pairs):
            if not isinstance(pair, (tuple, list)) or len(pair) not in (3, 4):
                raise TypeError(f"pairs[{i}] must be (points1, points2, K1) or (points1, "
                                f"points2, K1, K2), got {type(pair).__name__} of length "
                                f"{len(pair) if hasattr(pair, '__len__') else '?'}")
            p1, p2, K1, *rest = pair
            K2 = rest[0] if rest else None
            prepared.append(self._prepare(p1, p2, K1, K2, distCoeffs1, distCoeffs2, threshold))
        if _mask is not None:
            _checks.writable_mask(_mask, prepared[0]["n"])
        qualities = None
        if scores is not None:
            if not isinstance(scores, (list, tuple)) or len(scores) != len(prepared):
                got = (f"{len(scores)} entries" if isinstance(scores, (list, tuple))
                       else type(scores).__name__)
                raise ValueError(f"scores must be a list of one (N_i,) array (or None) per "
                                 f"pair, {len(prepared)} entries; got {got}")
            qualities = [None if q is None else _checks.match_scores(
                "scores" if len(prepared) == 1 else f"scores[{i}]", q, p["n"])
                for i, (q, p) in enumerate(zip(scores, prepared))]
        results = self._run(prepared, chosen, prob, max_iters, qualities=qualities)
        out = []
        for r, prep in zip(results, prepared):
            E, mask = self._outputs(r, prep["n"], _mask)
            out.append((E, mask, self._info(r, prep)) if return_info else (E, mask))
        return out

    def filter_matches(self, kp1, kp2=None, matches=None, K1=None, K2=None, *,
                       threshold: float = 1.0, prob: float = 0.999, maxIters: int = 1000,
                       refine=_UNSET, distCoeffs1=None, distCoeffs2=None,
                       return_info: bool = False):
        """Keep the matches consistent with the essential matrix BCLNet (+ refinement) finds.

        Args:
            kp1, kp2: keypoints of image 1 / 2: ``list[cv2.KeyPoint]`` or ``(K_i, 2)`` pixel
                arrays.
            matches: ``list[cv2.DMatch]`` (``queryIdx`` into ``kp1``, ``trainIdx`` into
                ``kp2``, as ``matcher.match(des1, des2)`` gives), a k-NN list of lists
                (``knnMatch``; the first match of each list is used, empty lists are dropped),
                or an ``(M, 2)`` integer array / tensor of ``[idx1, idx2]`` rows. Matcher
                outputs and kornia LAFs too (``bclfilter.api.inputs``): ``filter_matches(pred, K1,
                K2)`` with a LightGlue / SuperGlue / hloc dict ``pred`` in place of ``kp1,
                kp2, matches``; LAFs ``(1, N, 2, 3)`` as ``kp1`` / ``kp2``.
            K1, K2: ``(3, 3)`` camera matrices (``K2`` defaults to ``K1``).
            threshold: pixels. prob, maxIters, refine: as in ``find_essential``.
            distCoeffs1, distCoeffs2: OpenCV distortion coefficients of image 1 / 2, undone
                before the network (``cv2.undistortPoints``).
        Returns:
            The kept matches in the type given (a list of the same objects, an ``(M', 2)``
            array of the same dtype, a tensor on the same device, or the matcher's dict with
            the rejected matches removed), plus ``info`` (with ``E``, ``mask (M,)`` bool over the
            input matches and everything ``find_essential`` reports) if ``return_info``.
            Fewer than 5 usable matches give an empty result and ``info["fallback"]`` says so.
        """
        item = _filter_item(kp1, kp2, matches, K1, K2)
        return self.filter_matches_batch([item], threshold=threshold, prob=prob,
                                         maxIters=maxIters, refine=refine,
                                         distCoeffs1=distCoeffs1, distCoeffs2=distCoeffs2,
                                         return_info=return_info)[0]

    def filter_matches_batch(self, items: Sequence[tuple], *, threshold: float = 1.0,
                             prob: float = 0.999, maxIters: int = 1000, refine=_UNSET,
                             distCoeffs1=None, distCoeffs2=None,
                             return_info: bool = False) -> list:
        """``filter_matches`` for many pairs: ``items = [(kp1, kp2, matches, K1, K2), ...]``
        (``K2`` may be ``None`` or left out; ``(pred, K1[, K2])`` for a matcher's dict); one
        result per item, equal to the per-pair one."""
        chosen = _resolve_refine(_UNSET, self.refine if refine is _UNSET else refine)
        prob = _checks.positive("prob", prob, below_one=True)
        max_iters = _checks.max_iters(maxIters)
        parsed, prepared, slots = [], [], []
        for i, item in enumerate(items):
            if isinstance(item, (tuple, list)) and item and is_matcher_output(item[0]) \
                    and len(item) in (2, 3):
                kp1, kp2, pairs, rebuild = split_matcher_output(item[0])
                K1, K2 = item[1], item[2] if len(item) == 3 else None
                pts1, pts2 = _keypoints("keypoints0", kp1), _keypoints("keypoints1", kp2)
                _check_range(pairs, len(pts1), len(pts2))
                parsed.append((pairs, rebuild))
                prep = self._prepare(pts1[pairs[:, 0]], pts2[pairs[:, 1]], K1, K2, distCoeffs1,
                                     distCoeffs2, threshold, n_min=0)
                prep["prior"] = None  # a matcher's dict carries no keypoint frames for AdaLAM
                slots.append(len(prepared) if len(pairs) >= 5 else None)
                if len(pairs) >= 5:
                    prepared.append(prep)
                continue
            if not isinstance(item, (tuple, list)) or len(item) not in (4, 5):
                raise TypeError(f"items[{i}] must be (kp1, kp2, matches, K1[, K2]) or (pred, "
                                f"K1[, K2]) with a matcher's output dict pred")
            kp1, kp2, matches, K1, *rest = item
            K2 = rest[0] if rest else None
            pts1, pts2 = _keypoints("kp1", kp1), _keypoints("kp2", kp2)
            pairs, rebuild = _matches(matches, len(pts1), len(pts2))
            parsed.append((pairs, rebuild))
            # checks the cameras and threshold even when there are too few matches
            prep = self._prepare(pts1[pairs[:, 0]], pts2[pairs[:, 1]], K1, K2, distCoeffs1,
                                 distCoeffs2, threshold, n_min=0)
            if len(pairs) >= 5:
                slots.append(len(prepared))
                # cv2.KeyPoint frames + DMatch distances: AdaLAM's local affine check as a prior
                Ka = _checks.camera_matrix("K1", K1)
                Kb = Ka if K2 is None else _checks.camera_matrix("K2", K2)
                prep["prior"] = keypoint_prior(kp1, kp2, matches, pairs, image_size_from_K(Ka),
                                               image_size_from_K(Kb))
                prepared.append(prep)
            else:
                slots.append(None)
        priors = [None if p["prior"] is None else p["prior"][0] for p in prepared]
        results = self._run(prepared, chosen, prob, max_iters, priors) if prepared else []
        out = []
        for (pairs, rebuild), slot in zip(parsed, slots):
            if slot is None:
                keep = np.zeros(len(pairs), bool)
                info = {"E": None, "mask": keep, "num_inliers": 0, "backend": None,
                        "fallback": f"fewer than 5 matches ({len(pairs)}): nothing to verify, "
                                    f"nothing kept", "probabilities": np.zeros(len(pairs)),
                        "kept": np.zeros(0, np.int64), "candidates": np.zeros(0, np.int64),
                        "timings": {}, "weights": self.weights, "degenerate": None,
                        "network_points": None}
            else:
                r = results[slot]
                keep = r.inliers
                info = {"E": r.E, "mask": keep, **self._info(r, prepared[slot])}
                prior = prepared[slot]["prior"]
                info["prior"] = None if prior is None else prior[1]
            kept = rebuild(keep)
            out.append((kept, info) if return_info else kept)
        return out


def _keypoints(name: str, kp) -> np.ndarray:
    """``list[cv2.KeyPoint]`` or ``(K, 2)`` / ``(K, 1, 2)`` array -> ``(K, 2)`` float64."""
    if isinstance(kp, (list, tuple)) and kp and isinstance(kp[0], cv2.KeyPoint):
        bad = [i for i, k in enumerate(kp) if not isinstance(k, cv2.KeyPoint)]
        if bad:
            raise TypeError(f"{name} mixes cv2.KeyPoint with {type(kp[bad[0]]).__name__} "
                            f"(index {bad[0]})")
        return _checks.points(name, [k.pt for k in kp])
    if is_laf(kp):  # kornia local affine frames: their centres
        kp = laf_centers(kp)
    return _checks.points(name, kp)


def _matches(matches, n1: int, n2: int):
    """Index pairs ``(M, 2)`` of the matches and a function rebuilding the input type from a
    keep mask ``(M,)``."""
    if isinstance(matches, np.ndarray) or isinstance(matches, torch.Tensor):
        arr = _checks.plain_array_input("matches", matches)
        if arr.dtype.kind not in "iu":
            raise TypeError(f"match index arrays must be integers, got dtype {arr.dtype}")
        if arr.ndim != 2 or arr.shape[1] != 2:
            if arr.size == 0:
                arr = arr.reshape(0, 2)
            else:
                raise ValueError(f"match index arrays must have shape (M, 2), got {arr.shape}")
        pairs = arr.astype(np.int64)

        def rebuild(keep):
            if isinstance(matches, torch.Tensor):  # tensors in, tensors out (same device)
                return matches.reshape(-1, 2)[torch.as_tensor(keep, device=matches.device)]
            return arr[keep]
    elif isinstance(matches, (list, tuple)):
        items = list(matches)
        firsts, used = [], []
        for i, m in enumerate(items):
            if isinstance(m, cv2.DMatch):
                firsts.append(m)
                used.append(i)
            elif isinstance(m, (list, tuple)):
                if len(m) == 0:
                    continue
                if not isinstance(m[0], cv2.DMatch):
                    raise TypeError(f"matches[{i}] must be a list of cv2.DMatch (knnMatch), got "
                                    f"a list of {type(m[0]).__name__}")
                firsts.append(m[0])
                used.append(i)
            else:
                raise TypeError(f"matches must be a list of cv2.DMatch, a knnMatch list of "
                                f"lists, or an (M, 2) int array; matches[{i}] is "
                                f"{type(m).__name__}")
        pairs = np.array([[m.queryIdx, m.trainIdx] for m in firsts], np.int64).reshape(-1, 2)
        used_idx = np.asarray(used, dtype=np.int64)

        def rebuild(keep):
            return [items[i] for i in used_idx[keep]]
    else:
        raise TypeError(f"matches must be a list of cv2.DMatch, a knnMatch list of lists, or an "
                        f"(M, 2) int array, got {type(matches).__name__}")
    _check_range(pairs, n1, n2)
    return pairs, rebuild


def _check_range(pairs: np.ndarray, n1: int, n2: int) -> None:
    for col, (n, name) in enumerate(((n1, "kp1 (queryIdx)"), (n2, "kp2 (trainIdx)"))):
        bad = (pairs[:, col] < 0) | (pairs[:, col] >= n)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(f"match {j} indexes {name} at {int(pairs[j, col])}, outside "
                             f"[0, {n}) ({int(bad.sum())} such matches)")


def _filter_item(kp1, kp2, matches, K1, K2) -> tuple:
    """``filter_matches``'s arguments as one ``filter_matches_batch`` item: ``(kp1, kp2,
    matches, K1, K2)``, or ``(pred, K1, K2)`` for a matcher's dict (given positionally,
    ``filter_matches(pred, K1, K2)``, or by keyword, ``filter_matches(pred, K1=K)``)."""
    if is_matcher_output(kp1):
        if K1 is None:  # positional: the cameras arrive in the kp2 / matches slots
            K1, K2, rest = kp2, matches if K2 is None else K2, None
        else:
            rest = kp2 if kp2 is not None else matches
        if rest is not None:
            raise TypeError("filter_matches(pred, K1[, K2]) with a matcher's dict takes no "
                            "separate keypoints or matches")
        if K1 is None:
            raise TypeError("filter_matches(pred, K1[, K2]) needs the camera matrix K1")
        return (kp1, K1, K2)
    missing = [n for n, v in (("kp2", kp2), ("matches", matches), ("K1", K1)) if v is None]
    if missing:
        raise TypeError(f"filter_matches(kp1, kp2, matches, K1[, K2]) is missing {missing}")
    return (kp1, kp2, matches, K1, K2)


# ----------------------------------------------------------------------------------------------
# module-level functions
# ----------------------------------------------------------------------------------------------

_DEFAULT_FILTERS: dict[tuple, BCLFilter] = {}


def _filter_for(model, device, precision=None) -> BCLFilter:
    if model is not None:
        return BCLFilter(model, device=device, precision=precision)
    path = default_weights_path()
    key = (str(device), str(path), path.is_file() and path.stat().st_mtime, precision)
    if key not in _DEFAULT_FILTERS:
        _DEFAULT_FILTERS.clear()
        _DEFAULT_FILTERS[key] = BCLFilter(device=device, precision=precision)
    return _DEFAULT_FILTERS[key]


def _ov_camera(points1, points2, cameraMatrix=None, method=_UNSET, prob=0.999, threshold=1.0,
               maxIters=1000, mask=None, *, cameraMatrix2=None):
    """(points1, points2, cameraMatrix[, method[, prob[, threshold[, maxIters[, mask]]]]])"""


def _ov_focal(points1, points2, focal=1.0, pp=(0.0, 0.0), method=_UNSET, prob=0.999,
              threshold=1.0, maxIters=1000, mask=None):
    """(points1, points2[, focal[, pp[, method[, prob[, threshold[, maxIters[, mask]]]]]]])"""


def _ov_dist(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2, distCoeffs2,
             method=_UNSET, prob=0.999, threshold=1.0, mask=None, *, maxIters=1000):
    """(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2, distCoeffs2[, method[,
    prob[, threshold[, mask]]]])"""


def _ov_usac(points1, points2, cameraMatrix1, cameraMatrix2, dist_coeff1, dist_coeff2, params,
             mask=None):
    """(points1, points2, cameraMatrix1, cameraMatrix2, dist_coeff1, dist_coeff2, params[,
    mask])"""


def _is_scalar(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and np.ndim(v) == 0


def _pick_overload(args: tuple, kwargs: dict):
    if ({"params", "dist_coeff1", "dist_coeff2"} & set(kwargs)
            or any(isinstance(a, cv2.UsacParams) for a in args)):
        return _ov_usac
    if {"focal", "pp"} & set(kwargs) or (args and _is_scalar(args[0])):
        return _ov_focal
    if ({"cameraMatrix1", "distCoeffs1", "distCoeffs2"} & set(kwargs)
            or (len(args) >= 2 and not isinstance(args[1], (numbers.Integral, str)))):
        return _ov_dist
    return _ov_camera


# Typed call forms for type checkers (the implementation below dispatches at run time).
_Arr = Any  # points / cameras: numpy arrays, lists, CPU tensors
_EMask = Tuple[Optional[np.ndarray], np.ndarray]
_EMaskInfo = Tuple[Optional[np.ndarray], np.ndarray, Dict[str, Any]]


@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, cameraMatrix: _Arr = ..., method: Any = ...,
                       prob: float = ..., threshold: float = ..., maxIters: int = ...,
                       mask: np.ndarray | None = ..., *, cameraMatrix2: _Arr | None = ...,
                       refine: Any = ..., model: Any = ..., device: Any = ...,
                       return_info: Literal[False] = ...) -> _EMask: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, cameraMatrix: _Arr = ..., method: Any = ...,
                       prob: float = ..., threshold: float = ..., maxIters: int = ...,
                       mask: np.ndarray | None = ..., *, cameraMatrix2: _Arr | None = ...,
                       refine: Any = ..., model: Any = ..., device: Any = ...,
                       return_info: Literal[True]) -> _EMaskInfo: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, focal: float = ...,
                       pp: Tuple[float, float] = ..., method: Any = ..., prob: float = ...,
                       threshold: float = ..., maxIters: int = ...,
                       mask: np.ndarray | None = ..., *, refine: Any = ..., model: Any = ...,
                       device: Any = ..., return_info: Literal[False] = ...) -> _EMask: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, focal: float = ...,
                       pp: Tuple[float, float] = ..., method: Any = ..., prob: float = ...,
                       threshold: float = ..., maxIters: int = ...,
                       mask: np.ndarray | None = ..., *, refine: Any = ..., model: Any = ...,
                       device: Any = ..., return_info: Literal[True]) -> _EMaskInfo: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, cameraMatrix1: _Arr, distCoeffs1: _Arr,
                       cameraMatrix2: _Arr, distCoeffs2: _Arr, method: Any = ...,
                       prob: float = ..., threshold: float = ...,
                       mask: np.ndarray | None = ..., *, maxIters: int = ..., refine: Any = ...,
                       model: Any = ..., device: Any = ...,
                       return_info: Literal[False] = ...) -> _EMask: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, cameraMatrix1: _Arr, distCoeffs1: _Arr,
                       cameraMatrix2: _Arr, distCoeffs2: _Arr, method: Any = ...,
                       prob: float = ..., threshold: float = ...,
                       mask: np.ndarray | None = ..., *, maxIters: int = ..., refine: Any = ...,
                       model: Any = ..., device: Any = ...,
                       return_info: Literal[True]) -> _EMaskInfo: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, cameraMatrix1: _Arr, cameraMatrix2: _Arr,
                       dist_coeff1: _Arr, dist_coeff2: _Arr, params: cv2.UsacParams,
                       mask: np.ndarray | None = ..., *, refine: Any = ..., model: Any = ...,
                       device: Any = ..., return_info: Literal[False] = ...) -> _EMask: ...
@overload
def find_essential_bcl(points1: _Arr, points2: _Arr, cameraMatrix1: _Arr, cameraMatrix2: _Arr,
                       dist_coeff1: _Arr, dist_coeff2: _Arr, params: cv2.UsacParams,
                       mask: np.ndarray | None = ..., *, refine: Any = ..., model: Any = ...,
                       device: Any = ..., return_info: Literal[True]) -> _EMaskInfo: ...


def find_essential_bcl(points1, points2, *args, refine="method", model: BCLNet | None = None,
                       device: str | torch.device | None = None, return_info: bool = False,
                       precision: str | None = None, scores=None,
                       **kwargs) -> _EMask | _EMaskInfo:
    """``cv2.findEssentialMat`` with BCLNet in front: the same calls, the same return types.

    All four OpenCV overloads, positionally or by keyword (OpenCV's parameter names):

    1. ``(points1, points2, cameraMatrix[, method[, prob[, threshold[, maxIters[, mask]]]]])``,
       plus the keyword ``cameraMatrix2=`` for a second camera;
    2. ``(points1, points2[, focal[, pp[, method[, prob[, threshold[, maxIters[, mask]]]]]]])``:
       ``K = [[focal, 0, pp_x], [0, focal, pp_y], [0, 0, 1]]`` for both images (overload 1
       without a camera matrix means this with ``focal=1, pp=(0, 0)``: already normalized
       points);
    3. ``(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2, distCoeffs2[, method[,
       prob[, threshold[, mask]]]])``: the lens distortion is undone
       (``cv2.undistortPoints``) before the network; ``maxIters=`` by keyword;
    4. ``(points1, points2, cameraMatrix1, cameraMatrix2, dist_coeff1, dist_coeff2, params[,
       mask])`` with a ``cv2.UsacParams``: ``params.threshold`` (pixels), ``confidence`` and
       ``maxIterations`` are used, and the refinement is OpenCV's USAC with these params.

    Args:
        points1, points2: ``(N, 2)``, ``(N, 1, 2)`` or ``(1, N, 2)`` pixel coordinates, float32
            or float64 (arrays, lists, CPU tensors), ``N >= 5``.
        method: the robust estimator, with OpenCV's meaning (``cv2.RANSAC``, ``cv2.LMEDS``,
            ``cv2.USAC_*`` incl. ``USAC_PARALLEL``) on the network-guided candidates; not
            given: the default (PoseLib on the network's best-ranked points).
        prob, threshold, maxIters: as in OpenCV; ``threshold`` in pixels.
        mask: optional output array of ``N`` elements, filled in place (as OpenCV does).
        refine: ``"method"`` (default: the estimator ``method`` names), ``None`` for the
            paper's network-only estimate, or a backend name (``"magsac"``, ``"prosac"``,
            ``"ransac"``, ``"poselib"``, ...).
        model: an eval-mode ``BCLNet``; default the shipped / ``$BCLFILTER_WEIGHTS`` weights,
            or the estimator alone with a warning when there are none.
        device: where the network runs.
        precision: ``None`` (the model's setting, ``"auto"`` for the default model), ``"auto"``,
            ``"bf16"`` or ``"fp32"`` (``BCLNet.set_precision``).
        scores: optional ``(N,)`` the matcher's confidence per match, higher is better
            (``-`` Lowe's ratio, a LightGlue score): PoseLib samples all points in the order
            of its rank blended with the network's (``BCLFilter.find_essential``).
        return_info: also return a dict: ``R (3, 3)``, ``t (3,)`` (the pose, when an
            estimator gave one), ``selection`` (the never-worse check), ``probabilities
            (N,)``, ``kept (M,)``,
            ``candidates``, ``num_inliers``, ``backend``, ``fallback`` (reason or ``None``),
            ``timings`` (ms), ``threshold_normalized``, ``focal_mean``, ``weights``,
            ``overload``.

    Returns:
        ``(E, mask)``: ``E`` ``(3, 3)`` float64 (``None`` if no model was found), ``mask``
        ``(N, 1)`` uint8 of 0/1; ``(E, mask, info)`` with ``return_info``.

    Raises:
        ValueError: wrong shapes or sizes, ``N < 5``, NaN/inf, a singular camera matrix,
            an unknown method, conflicting ``method``/``refine``.
        TypeError: non-numeric input, an argument list no overload accepts.
    """
    overload = _pick_overload(args, kwargs)
    try:
        bound = inspect.signature(overload).bind(points1, points2, *args, **kwargs)
    except TypeError as exc:
        raise TypeError(f"find_essential_bcl{overload.__doc__.strip()}: {exc}") from None
    bound.apply_defaults()
    a = bound.arguments
    filt = _filter_for(model, device, precision)
    common = dict(threshold=a.get("threshold", 1.0), prob=a.get("prob", 0.999),
                  maxIters=a.get("maxIters", 1000), return_info=True, _mask=a.get("mask"))
    method = a.get("method", _UNSET)
    if overload is _ov_usac:
        params = a["params"]
        if not isinstance(params, cv2.UsacParams):
            raise TypeError(f"params must be a cv2.UsacParams, got {type(params).__name__}")
        _checks.usac_params(params)
        focal = _checks.mean_focal(_checks.camera_matrix("cameraMatrix1", a["cameraMatrix1"]),
                            _checks.camera_matrix("cameraMatrix2", a["cameraMatrix2"]))
        chosen = (_UsacParamsBackend(params, focal)
                  if isinstance(refine, str) and refine == "method"
                  else _resolve_refine(_UNSET, refine))
        common.update(threshold=params.threshold, prob=params.confidence,
                      maxIters=params.maxIterations)
        pair = (points1, points2, a["cameraMatrix1"], a["cameraMatrix2"])
        dists, name = (a["dist_coeff1"], a["dist_coeff2"]), "usac_params"
    else:
        if overload is _ov_focal:
            focal = _checks.positive("focal", a["focal"])
            pp = _checks.numeric_array("pp", a["pp"], "a principal point (x, y)").astype(float)
            if pp.shape != (2,) or not np.isfinite(pp).all():
                raise ValueError(f"pp must be a finite (x, y) pair, got {a['pp']!r}")
            K1 = np.array([[focal, 0, pp[0]], [0, focal, pp[1]], [0, 0, 1.0]])
            pair, d1, d2, name = (points1, points2, K1, None), None, None, "focal_pp"
        elif overload is _ov_dist:
            pair = (points1, points2, a["cameraMatrix1"], a["cameraMatrix2"])
            d1, d2, name = a["distCoeffs1"], a["distCoeffs2"], "distortion"
        else:
            K1 = a["cameraMatrix"]
            if K1 is None:
                K1 = np.eye(3)
                if a["cameraMatrix2"] is not None:
                    raise ValueError("cameraMatrix2 needs cameraMatrix (the first camera) too")
            pair, d1, d2, name = (points1, points2, K1, a["cameraMatrix2"]), None, None, "camera"
        chosen, dists = _resolve_refine(method, refine), (d1, d2)
    E, mask, info = filt._estimate([pair], *dists, chosen, **common,
                                   scores=None if scores is None else [scores])[0]
    info["overload"] = name
    return (E, mask, info) if return_info else (E, mask)


def filter_matches(kp1, kp2=None, matches=None, K1=None, K2=None, *, threshold: float = 1.0,
                   prob: float = 0.999, maxIters: int = 1000, refine="method",
                   model: BCLNet | None = None, device: str | torch.device | None = None,
                   distCoeffs1=None, distCoeffs2=None, return_info: bool = False):
    """Keep the matches consistent with the two-view geometry BCLNet finds.

    Args:
        kp1, kp2: ``list[cv2.KeyPoint]``, ``(K_i, 2)`` pixel arrays / tensors, or kornia LAFs
            ``(1, K_i, 2, 3)``. With ``cv2.KeyPoint``s and DMatch-type matches, AdaLAM's local
            affine check (keypoint scales, orientations, match distances; ``knnMatch`` lists
            give Lowe ratios) prefilters what the estimator sees (``bclfilter.pipeline.prior``).
        matches: ``list[cv2.DMatch]``, a ``knnMatch`` list of lists (first of each used), or an
            ``(M, 2)`` int array / tensor of ``[idx1, idx2]``. A LightGlue / SuperGlue / hloc
            dict replaces all three: ``filter_matches(pred, K1, K2)`` (``bclfilter.api.inputs``).
        K1, K2: ``(3, 3)`` camera matrices (``K2`` defaults to ``K1``).
        distCoeffs1, distCoeffs2: OpenCV distortion coefficients, undone before the network.
        threshold: pixels. prob, maxIters: for the robust estimator.
        refine: as in ``find_essential_bcl`` (default: the named method, or PoseLib).
        model, device: as in ``find_essential_bcl``.
        return_info: also return the info dict (``E``, ``mask (M,)`` over the input matches,
            ``fallback``, ...).
    Returns:
        The kept matches, in the type given (tensors stay tensors on their device, a dict
        comes back as a dict); ``(kept, info)`` with ``return_info``. Fewer than
        5 matches give an empty result (``info["fallback"]`` says so).
    Raises:
        ValueError: indices out of range, bad shapes, NaN/inf, singular cameras.
        TypeError: unsupported keypoint / match types.
    """
    return _filter_for(model, device).filter_matches(kp1, kp2, matches, K1, K2,
                                                      threshold=threshold, prob=prob,
                                                      maxIters=maxIters, refine=refine,
                                                      distCoeffs1=distCoeffs1,
                                                      distCoeffs2=distCoeffs2,
                                                      return_info=return_info)
