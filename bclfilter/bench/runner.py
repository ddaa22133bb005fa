"""Benchmark robust estimators and BCLNet side by side on the same pairs of a suite.

    python -m bclfilter.bench.runner --suite synthetic-v1 --methods ransac,magsac,poselib \\
        --threads 1 --json runs/bench/baselines.json --plot runs/bench/baselines.png
    bclfilter bench --suite rendered-v1 --methods magsac,bcl,bcl+magsac --weights my.pt

Every method sees exactly the same pairs (see :mod:`bclfilter.bench.suites`). Per inlier-ratio
bucket, and over all pairs, the benchmark reports the protocol's pose mAP5/10/20 (the BCLNet
paper's metric: mean of cumulative accuracies over 5-degree bins), the trapezoidal AUC5/10/20
(SuperGlue-style, a different metric), inlier precision / recall / F against the
ground-truth labels ``ys < 1e-4``, median rotation / translation errors, milliseconds per pair
and the number of failures (no pose: scored 180 / 90 degrees).

Methods
-------
``ransac``, ``magsac``, ``poselib``
    ``cv2.findEssentialMat`` with RANSAC / USAC_MAGSAC and PoseLib's LO-RANSAC (optional
    package) through :mod:`bclfilter.robust`, on normalized points with the pixel
    threshold divided by the pair's mean focal length; pose by ``cv2.recoverPose`` on the
    estimator's inliers; P/R/F of the estimator's inlier mask.
``bcl``
    BCLNet network only, the paper's protocol (:mod:`bclfilter.bench.evaluation`): pose by
    ``cv2.recoverPose`` on the 10 % smallest residuals under the network's ``E_hat``; P/R/F of
    its full-size verification (residual < 1e-4).
``bcl+magsac``
    BCLNet followed by USAC_MAGSAC on the points it verifies
    (``bclfilter.pipeline.core.estimate_normalized(refine="USAC_MAGSAC")``; when that module is
    not installed, an equivalent built into this file). Pose by ``cv2.recoverPose`` on the
    final inliers (OpenCV's Sampson test over all points), P/R/F of that mask.

A method that raises on a pair is recorded as a failure for that pair; the run goes on.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bclfilter.bench.metrics import FAILED_ERR_R_DEG, FAILED_ERR_T_DEG
from bclfilter.bench.pairs import INLIER_THRESHOLD
from bclfilter.features import EXTRACTORS, MATCHERS

__all__ = [
    "DEFAULT_METHODS",
    "METHODS",
    "RANDOM_WEIGHTS_LABEL",
    "add_arguments",
    "format_markdown",
    "main",
    "plot_results",
    "run_bench",
    "run_from_args",
]

RANDOM_WEIGHTS_LABEL = "BCLNet (RANDOM WEIGHTS)"
ALL_BUCKET = "all"


@dataclass(frozen=True)
class MethodSpec:
    key: str
    label: str
    backend: str | None  # estimator backend name, None for the network-only method
    uses_model: bool
    #: ``PipelineConfig`` changes of a pipeline method (``None``: the defaults)
    config: tuple = ()


METHODS: dict[str, MethodSpec] = {
    m.key: m for m in (
        MethodSpec("ransac", "cv2 RANSAC", "RANSAC", False),
        MethodSpec("magsac", "cv2 USAC_MAGSAC", "USAC_MAGSAC", False),
        MethodSpec("poselib", "PoseLib LO-RANSAC", "POSELIB", False),
        MethodSpec("bcl", "BCLNet", None, True),
        MethodSpec("bcl+magsac", "BCLNet + USAC_MAGSAC", "USAC_MAGSAC", True),
        MethodSpec("default", "bclfilter default (BCLNet + PoseLib)", "POSELIB", True),
        MethodSpec("default+kp", "bclfilter default + keypoint frames (AdaLAM prior)",
                   "POSELIB", True),
        MethodSpec("default+clean", "bclfilter default, clean-input shortcut at 0.8",
                   "POSELIB", True, (("clean_inlier_ratio", 0.8),)),
        MethodSpec("default+noclean", "bclfilter default without the clean-input shortcut",
                   "POSELIB", True, (("clean_inlier_ratio", None),)),
        MethodSpec("default+clean0.6i1k", "bclfilter default, clean-input shortcut at 0.6, "
                   "its PoseLib run at 1000 iterations", "POSELIB", True,
                   (("clean_inlier_ratio", 0.6), ("clean_min_iters", 1000),
                    ("clean_max_iters", 1000))),
        MethodSpec("default+clean0.6i1k-refit", "as default+clean0.6i1k, no final refit",
                   "POSELIB", True, (("clean_inlier_ratio", 0.6), ("clean_min_iters", 1000),
                                     ("clean_max_iters", 1000), ("refit_rounds", 0))),
        MethodSpec("default+order", "bclfilter default, the matcher's confidence blended "
                   "into the network's ranking (all points, progressive sampling)", "POSELIB",
                   True),
        MethodSpec("default+order-top", "as default+order within the network's top subset",
                   "POSELIB", True),
        MethodSpec("default+net1000", "bclfilter default, the network on at most 1000 "
                   "evenly spread points", "POSELIB", True, (("network_max_points", 1000),)),
        MethodSpec("default+net500", "bclfilter default, the network on at most 500 "
                   "evenly spread points", "POSELIB", True, (("network_max_points", 500),)),
        MethodSpec("default+gmin100", "bclfilter default, PoseLib behind the network at "
                   "least 100 iterations (PoseLib's own minimum: 1000)", "POSELIB", True,
                   (("guided_min_iters", 100),)),
        MethodSpec("poselib+order", "PoseLib, sampling in the matcher's confidence order",
                   "POSELIB", False),
        MethodSpec("adalam+poselib", "AdaLAM + PoseLib", "POSELIB", False),
        MethodSpec("adalam+magsac", "AdaLAM + USAC_MAGSAC", "USAC_MAGSAC", False),
    )
}
#: Methods that need keypoint frames and match scores (``images:`` suites).
FRAME_METHODS = ("default+kp", "adalam+poselib", "adalam+magsac")
#: Variants of the default path measured on request only.
VARIANT_METHODS = ("default+clean", "default+noclean", "default+clean0.6i1k",
                   "default+clean0.6i1k-refit", "poselib+order", "default+order",
                   "default+order-top", "default+net1000", "default+net500", "default+gmin100")
DEFAULT_METHODS = tuple(m for m in METHODS if m not in FRAME_METHODS + VARIANT_METHODS)


# ----------------------------------------------------------------------------- per pair


def _failure(error: str | None, n: int, gt: np.ndarray, ms: float) -> dict:
    from bclfilter.bench.metrics import classification_prf

    p, r, f = classification_prf(np.zeros(n, bool), gt)
    return {"err_R": FAILED_ERR_R_DEG, "err_t": FAILED_ERR_T_DEG, "precision": p, "recall": r,
            "f1": f, "ms": ms, "failed": True, "error": error, "fallback": None,
            "num_inliers": 0}


class _Runner:
    """Runs one method on one pair; ``__call__(pair) -> record`` (never raises)."""

    def __init__(self, spec: MethodSpec, model, threshold_px: float, prob: float,
                 max_iters: int, device):
        self.spec = spec
        self.model = model
        self.threshold_px = threshold_px
        self.prob = prob
        self.max_iters = max_iters
        self.device = device
        self.implementation = spec.backend or "bclfilter.bench.evaluation (paper protocol)"
        self._pipeline = None
        if spec.backend is not None and not spec.uses_model:
            from bclfilter.robust import get_backend

            get_backend(spec.backend)  # fail before the run: unknown name, PoseLib missing
            self.implementation = f"bclfilter.robust {spec.backend}"
        if spec.key.startswith("adalam"):
            self.implementation = (f"bclfilter.pipeline.prior (kornia AdaLAM on the putative "
                                   f"matches) + "
                                   f"bclfilter.robust {spec.backend}")
        if spec.uses_model and spec.backend is not None:
            from bclfilter.pipeline.core import estimate_normalized

            self._pipeline = estimate_normalized
            self.implementation = "bclfilter.pipeline.core.estimate_normalized"

    def __call__(self, pair) -> dict:
        x = np.asarray(pair.xs, np.float64)
        gt = np.asarray(pair.ys) < INLIER_THRESHOLD
        th = float(pair.threshold_normalized(self.threshold_px))
        t0 = time.perf_counter()
        try:
            rec = self._run(pair, x, gt, th, t0)
        except Exception as exc:  # noqa: BLE001 - one bad pair must not end the benchmark
            ms = (time.perf_counter() - t0) * 1e3
            last = traceback.extract_tb(exc.__traceback__)[-1]
            rec = _failure(f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:"
                           f"{last.lineno})", len(x), gt, ms)
        return rec

    # -- the methods
    def _run(self, pair, x, gt, th, t0) -> dict:
        # OpenCV runs in the pair's pixel frame, as for a user calling it on pixel coordinates
        # (its USAC estimators are not scale-invariant; see bclfilter.robust).
        focal = th and self.threshold_px / th
        if not self.spec.uses_model:
            from bclfilter.robust import get_backend

            backend = get_backend(self.spec.backend, focal=focal)
            sel = np.arange(len(x))
            if self.spec.key.startswith("adalam"):
                sel = np.flatnonzero(_frame_prior(pair))
            order = None
            if self.spec.key == "poselib+order":  # best first: Lowe ratio / 1 - LightGlue score
                order = np.argsort(_matcher_ratios(pair), kind="stable")
            est = backend.estimate(x[sel, :2], x[sel, 2:], th, prob=self.prob,
                                   max_iters=self.max_iters, order=order)
            if not est.ok:
                return _failure(est.error, len(x), gt, (time.perf_counter() - t0) * 1e3)
            inliers = np.zeros(len(x), bool)
            inliers[sel] = est.inliers
            return self._finish(est.E, x, inliers, gt, pair, t0, pose=(est.R, est.t))
        if self.spec.backend is None:
            return self._network_only(pair, x, gt, t0)
        prior = [_frame_prior(pair)] if self.spec.key == "default+kp" else None
        from bclfilter.pipeline.config import PipelineConfig

        res = self._pipeline(self.model, x[:, :2], x[:, 2:], th, refine=self.spec.backend,
                             prob=self.prob, max_iters=self.max_iters, device=self.device,
                             focal=focal, config=PipelineConfig(**dict(self.spec.config)),
                             **({"prior": prior[0]} if prior else {}),
                             **({"quality": -_matcher_ratios(pair)}
                                if self.spec.key.startswith("default+order") else {}),
                             **({"candidates": "top"} if self.spec.key == "default+order-top"
                                else {}))
        return self._finish(res.E, x, np.asarray(res.inliers, bool), gt, pair, t0,
                            fallback=res.fallback, pose=(res.R, res.t))

    def _finish(self, E, x, inliers, gt, pair, t0, fallback=None, pose=(None, None)) -> dict:
        from bclfilter.bench.metrics import classification_prf
        from bclfilter.geometry import pose_error_deg, recover_pose

        # timing includes recoverPose: what a user pays for a pose
        if E is None or not np.all(np.isfinite(E)) or inliers.sum() < 5:
            rec = _failure("no essential matrix" if E is None
                           else f"{int(inliers.sum())} inliers (< 5)", len(x), gt,
                           (time.perf_counter() - t0) * 1e3)
            rec["fallback"] = fallback
            return rec
        R, t = pose
        if R is None:  # the estimator gave no pose of its own
            R, t, _, _ = recover_pose(np.asarray(E, np.float64), x[:, :2], x[:, 2:],
                                      mask=inliers)
        ms = (time.perf_counter() - t0) * 1e3
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            rec = _failure("recoverPose gave a non-finite pose", len(x), gt, ms)
            rec["fallback"] = fallback
            return rec
        err_R, err_t = pose_error_deg(R, t, pair.R, pair.t)
        p, r, f = classification_prf(inliers, gt)
        return {"err_R": float(err_R), "err_t": float(err_t), "precision": p, "recall": r,
                "f1": f, "ms": ms, "failed": False, "error": None, "fallback": fallback,
                "num_inliers": int(inliers.sum())}

    def _forward(self, x):
        import torch

        xt = torch.as_tensor(x, dtype=torch.float32, device=self.device)[None]
        with torch.inference_mode():
            return self.model(xt)

    def _network_only(self, pair, x, gt, t0) -> dict:
        from bclfilter.bench.evaluation import network_only_pose
        from bclfilter.bench.metrics import classification_prf
        from bclfilter.geometry import pose_error_deg

        out = self._forward(x)
        E = out.E_hat[0].double().cpu().numpy()
        res = out.residuals[0].double().cpu().numpy()
        R, t = network_only_pose(E, x, res)
        ms = (time.perf_counter() - t0) * 1e3
        pred = res < INLIER_THRESHOLD
        p, r, f = classification_prf(pred, gt)
        if R is None:
            rec = _failure("network-only pose failed (too few points or non-finite E)",
                           len(x), gt, ms)
            rec.update(precision=p, recall=r, f1=f, num_inliers=int(pred.sum()))
            return rec
        err_R, err_t = pose_error_deg(R, t, pair.R, pair.t)
        return {"err_R": float(err_R), "err_t": float(err_t), "precision": p, "recall": r,
                "f1": f, "ms": ms, "failed": False, "error": None, "fallback": None,
                "num_inliers": int(pred.sum())}


def _matcher_ratios(pair) -> np.ndarray:
    """``(N,)`` the matcher's doubt per match, lower is better (Lowe's ratio; one minus
    LightGlue's score), from a pair that records it (``images:`` and HDF5 suites)."""
    ratios = getattr(pair, "ratios", None)
    if ratios is None or len(ratios) != len(pair.xs):
        raise ValueError("this method needs the matcher's per-match ratios or scores (an "
                         "images: or h5: suite); the pair has coordinates only")
    return np.asarray(ratios, np.float64)


def _frame_prior(pair) -> np.ndarray:
    """AdaLAM's ``(N,)`` mask of a pair with keypoint frames (an ``images:`` suite pair)."""
    from bclfilter.pipeline.prior import adalam_mask

    f1, f2 = getattr(pair, "features1", None), getattr(pair, "features2", None)
    if f1 is None or f2 is None:
        raise ValueError("this method needs keypoint frames and match distances (an images: "
                         "suite); the pair has coordinates only")
    k1, k2 = f1.keypoints, f2.keypoints
    if np.isnan(k1[:, 2:4]).any() or np.isnan(k2[:, 2:4]).any():
        raise ValueError("this method needs keypoint frames (size, angle): SIFT features; "
                         "--features other than sift keep none")
    d1 = np.asarray(pair.distances, np.float64)
    d2 = np.maximum(np.asarray(pair.second_distances, np.float64), 1e-12)
    idx = np.stack([pair.idx1, pair.idx2], axis=1)
    return adalam_mask(k1[:, :2], k2[:, :2], idx, k1[:, 2], k2[:, 2], k1[:, 3], k2[:, 3],
                       scores=(d1 / d2) ** 2, hw1=(f1.height, f1.width),
                       hw2=(f2.height, f2.width))


# ----------------------------------------------------------------------------- aggregation


def _environment(threads: int | None = None) -> dict:
    import cv2
    import torch

    env = {"python": platform.python_version(), "platform": platform.platform(),
           "processor": platform.processor() or platform.machine(), "numpy": np.__version__,
           "torch": torch.__version__, "opencv": cv2.__version__,
           "torch_threads": torch.get_num_threads(), "opencv_threads": cv2.getNumThreads()}
    try:
        import poselib

        env["poselib"] = getattr(poselib, "__version__", "installed")
    except ImportError:
        env["poselib"] = None
    if threads is not None:
        env["threads"] = threads
    return env


def _aggregate(records: list[dict]) -> dict:
    from bclfilter.bench.metrics import summarize

    if not records:
        return {"num_pairs": 0}
    out = summarize([{k: r[k] for k in ("err_R", "err_t", "precision", "recall", "f1")}
                     for r in records])
    ms = np.array([r["ms"] for r in records])
    out["ms_per_pair"] = float(ms.mean())
    out["ms_median"] = float(np.median(ms))
    out["failures"] = int(sum(r["failed"] for r in records))
    out["fallbacks"] = int(sum(r["fallback"] is not None for r in records))
    return out


def _pairs_and_buckets(suite_pairs) -> tuple[list, list[str], str | None, dict]:
    pairs = list(getattr(suite_pairs, "pairs", suite_pairs))
    buckets = list(getattr(suite_pairs, "buckets", ()))
    for p in pairs:
        if p.bucket not in buckets:
            buckets.append(p.bucket)
    return pairs, buckets, getattr(suite_pairs, "name", None), dict(
        getattr(suite_pairs, "info", {}) or {})


def run_bench(suite_pairs, methods: Sequence[str] = DEFAULT_METHODS, model=None,
              threshold_px: float = 1.0, *, prob: float = 0.999, max_iters: int = 1000,
              random_weights: bool = False, weights: str | None = None, device=None,
              progress: bool = False, per_pair: bool = True, warmup: bool = True) -> dict:
    """Run ``methods`` on the same pairs and aggregate the metrics per bucket.

    Args:
        suite_pairs: a :class:`bclfilter.bench.suites.Suite`, or a sequence of pairs with ``xs``
            ``(N, 4)``, ``ys`` ``(N,)``, ``R`` ``(3, 3)``, ``t`` ``(3,)``, ``bucket``,
            ``inlier_ratio`` and ``threshold_normalized(threshold_px)``.
        methods: keys of :data:`METHODS`.
        model: an eval-mode ``BCLNet`` for ``bcl`` / ``bcl+magsac``.
        threshold_px: inlier threshold in pixels (converted per pair).
        prob, max_iters: robust-estimator settings (OpenCV's defaults).
        random_weights: the model has random weights: its rows get the label
            ``"BCLNet (RANDOM WEIGHTS)"``.
        weights: where the model's weights came from (recorded only).
        device: where the model runs (default: the model's device).
        progress: a tqdm bar over the pairs (stderr).
        per_pair: keep the per-pair records in the result.
        warmup: run every method once on the first pair before timing.

    Returns:
        A JSON-serialisable dict: ``results[method][bucket]`` holds
        :func:`bclfilter.bench.metrics.summarize`'s keys plus ``ms_per_pair``, ``ms_median``,
        ``failures``, ``fallbacks`` (``{"num_pairs": 0}`` for an empty bucket); bucket
        ``"all"`` covers every pair. Also ``labels``, ``implementations``, ``bucket_stats``
        (pairs and mean inlier ratios per bucket), ``errors`` (first errors per method),
        ``environment`` and, if asked, ``per_pair``.

    Raises:
        ValueError: unknown method, a BCLNet method without a model, or no pairs.
    """
    pairs, buckets, suite_name, suite_info = _pairs_and_buckets(suite_pairs)
    if not pairs:
        raise ValueError("run_bench: no pairs to benchmark")
    methods = list(dict.fromkeys(methods))
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; expected a subset of {list(METHODS)}")
    if model is None and any(METHODS[m].uses_model for m in methods):
        raise ValueError(f"methods {[m for m in methods if METHODS[m].uses_model]} need a BCLNet "
                         "model (bclfilter.load_model(), or a random one with "
                         "random_weights=True)")
    if not threshold_px > 0:
        raise ValueError(f"threshold_px must be > 0, got {threshold_px}")
    if model is not None and device is None:
        device = next(model.parameters()).device

    runners = {m: _Runner(METHODS[m], model, float(threshold_px), float(prob), int(max_iters),
                          device) for m in methods}
    labels = {}
    for m in methods:
        label = METHODS[m].label
        if METHODS[m].uses_model and random_weights:
            label = label.replace("BCLNet", RANDOM_WEIGHTS_LABEL, 1)
        labels[m] = label
    if warmup:
        for run in runners.values():
            run(pairs[0])

    records: dict[str, list[dict]] = {m: [] for m in methods}
    iterator: Iterable = pairs
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(pairs, desc="bench", unit="pair", file=sys.stderr)
        iterator = bar
    for pair in iterator:
        for m in methods:
            rec = runners[m](pair)
            rec["pair"] = int(getattr(pair, "index", len(records[m])))
            rec["bucket"] = pair.bucket
            records[m].append(rec)
    if bar is not None:
        bar.close()

    results: dict[str, dict] = {}
    for m in methods:
        by = {b: [r for r in records[m] if r["bucket"] == b] for b in buckets}
        results[m] = {b: _aggregate(rs) for b, rs in by.items()}
        results[m][ALL_BUCKET] = _aggregate(records[m])
    stats = {}
    for b in [*buckets, ALL_BUCKET]:
        ps = pairs if b == ALL_BUCKET else [p for p in pairs if p.bucket == b]
        nominal = [p.nominal_ratio for p in ps if getattr(p, "nominal_ratio", None) is not None]
        stats[b] = {
            "num_pairs": len(ps),
            "mean_inlier_ratio": float(np.mean([p.inlier_ratio for p in ps])) if ps else None,
            "mean_nominal_ratio": float(np.mean(nominal)) if nominal else None,
            "mean_num_points": float(np.mean([len(p.xs) for p in ps])) if ps else None,
        }
    errors = {}
    for m in methods:
        errs = [r for r in records[m] if r["error"] is not None]
        if errs:
            errors[m] = {"count": len(errs), "first": errs[0]["error"], "pair": errs[0]["pair"]}
    no_focal = sum(not getattr(p, "has_focal", True) for p in pairs)
    out = {
        "format": "bclfilter-bench/1",
        "suite": suite_name,
        "suite_info": suite_info,
        "threshold_px": float(threshold_px),
        "prob": float(prob),
        "max_iters": int(max_iters),
        "methods": methods,
        "labels": labels,
        "implementations": {m: runners[m].implementation for m in methods},
        "random_weights": bool(random_weights and any(METHODS[m].uses_model for m in methods)),
        "weights": weights,
        "buckets": [*buckets, ALL_BUCKET],
        "bucket_stats": stats,
        "results": results,
        "errors": errors,
        "pairs_without_focal": int(no_focal),
        "environment": _environment(),
    }
    if per_pair:
        out["per_pair"] = records
    return out


# ----------------------------------------------------------------------------- reporting


def _pct(v) -> str:
    return "—" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{100 * v:.2f}"


def _deg(v) -> str:
    return "—" if v is None else f"{v:.2f}"


def format_markdown(result: dict) -> str:
    """The result of :func:`run_bench` as markdown: one table per bucket, then ``all``."""
    lines = []
    suite = result.get("suite") or "pairs"
    lines.append(f"## bclfilter bench: {suite}, threshold {result['threshold_px']:g} px, "
                 f"prob {result['prob']:g}, max_iters {result['max_iters']}")
    lines.append("")
    lines.append("mAP = the protocol's (BCLNet paper) mean of cumulative pose accuracies over "
                 "5-degree bins; AUC = trapezoidal area under the pose-recall curve "
                 "(SuperGlue-style), a different metric. Pose error = max(err_R, err_t); "
                 "failures score 180 / 90 degrees. P/R/F (%) of each method's final inlier "
                 "mask against ys < 1e-4. Errors in degrees; ms per pair on this machine.")
    if result.get("random_weights"):
        lines.append("")
        lines.append(f"**WARNING: rows labelled {RANDOM_WEIGHTS_LABEL} use an untrained "
                     "network. Their numbers say nothing about BCLNet.**")
    if result.get("pairs_without_focal"):
        lines.append("")
        lines.append(f"Note: {result['pairs_without_focal']} pairs have no focal lengths; "
                     "their pixel threshold was converted with an assumed focal of 1000 px.")
    header = ("| method | mAP5 | mAP10 | mAP20 | AUC5 | AUC10 | AUC20 | P | R | F | "
              "med err_R | med err_t | ms/pair | failures |")
    rule = "|" + "---|" * 14
    for b in result["buckets"]:
        st = result["bucket_stats"][b]
        lines.append("")
        desc = f"{st['num_pairs']} pairs"
        if st["mean_inlier_ratio"] is not None:
            desc += f", mean inlier ratio (ys < 1e-4) {100 * st['mean_inlier_ratio']:.1f}%"
        if st.get("mean_nominal_ratio") is not None:
            desc += f", construction {100 * st['mean_nominal_ratio']:.1f}%"
        if st.get("mean_num_points") is not None:
            desc += f", mean N {st['mean_num_points']:.0f}"
        lines.append(f"### bucket {b} ({desc})")
        lines.append("")
        if st["num_pairs"] == 0:
            lines.append("(no pairs)")
            continue
        lines.append(header)
        lines.append(rule)
        for m in result["methods"]:
            r = result["results"][m][b]
            fails = f"{r['failures']}"
            if r.get("fallbacks"):
                fails += f" (+{r['fallbacks']} fallbacks)"
            lines.append(
                f"| {result['labels'][m]} | {_pct(r['mAP5'])} | {_pct(r['mAP10'])} | "
                f"{_pct(r['mAP20'])} | {_pct(r['AUC5'])} | {_pct(r['AUC10'])} | "
                f"{_pct(r['AUC20'])} | {_pct(r.get('precision'))} | {_pct(r.get('recall'))} | "
                f"{_pct(r.get('f1'))} | {_deg(r['median_err_R'])} | {_deg(r['median_err_t'])} | "
                f"{r['ms_per_pair']:.1f} | {fails} |")
    if result.get("errors"):
        lines.append("")
        lines.append("Errors (recorded as failures):")
        for m, e in result["errors"].items():
            lines.append(f"- {result['labels'][m]}: {e['count']} pairs, first on pair "
                         f"{e['pair']}: {e['first']}")
    env = result.get("environment", {})
    lines.append("")
    lines.append(f"Environment: {env.get('processor')}, Python {env.get('python')}, "
                 f"numpy {env.get('numpy')}, torch {env.get('torch')}, OpenCV "
                 f"{env.get('opencv')}, PoseLib {env.get('poselib')}, torch threads "
                 f"{env.get('torch_threads')}, OpenCV threads {env.get('opencv_threads')}.")
    return "\n".join(lines) + "\n"


def plot_results(result: dict, path: str | Path) -> Path:
    """PNG of mAP5 and AUC5 against the buckets' mean inlier ratio, one line per method."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    buckets = [b for b in result["buckets"] if b != ALL_BUCKET
               and result["bucket_stats"][b]["num_pairs"] > 0]
    xs = [100 * result["bucket_stats"][b]["mean_inlier_ratio"] for b in buckets]
    fig = Figure(figsize=(10, 4), dpi=110)
    for k, (metric, title) in enumerate((("mAP5", "protocol mAP5 (%)"),
                                         ("AUC5", "trapezoidal AUC5 (%)"))):
        ax = fig.add_subplot(1, 2, k + 1)
        for m in result["methods"]:
            ys = [100 * result["results"][m][b][metric] for b in buckets]
            ax.plot(xs, ys, marker="o", label=result["labels"][m])
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{x:.0f}\n[{b}]" for x, b in zip(xs, buckets)], fontsize=8)
        ax.set_xlabel("mean inlier ratio of the bucket (ys < 1e-4, %)")
        ax.set_ylabel(title)
        ax.grid(True, alpha=0.3)
        ax.set_title(f"{result.get('suite') or 'pairs'}: {metric}")
    fig.axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


# ----------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the benchmark's options to ``parser`` (used by ``bclfilter bench``)."""
    parser.add_argument("--suite", default="synthetic-v1",
                        help="synthetic-v1, rendered-v1, synthetic-tiny, rendered-tiny, "
                             "h5:PATH (an OANet-layout HDF5 file), images:DIR (scene folders "
                             "with cameras.json) or images:strecha-mini; default synthetic-v1")
    parser.add_argument("--gaps", default=None,
                        help="images: suites: pair gaps, e.g. 2,3,4 (default) or 5-6; 'covisible': "
                             "the pairs of each scene's pairs.json (weights_tools.real_data)")
    parser.add_argument("--ratio", type=float, default=None,
                        help="images: suites: Lowe ratio test on the NN matches (default none)")
    parser.add_argument("--mutual", action="store_true",
                        help="images: suites: mutual nearest neighbours only")
    parser.add_argument("--features", choices=EXTRACTORS, default="sift",
                        help="images: suites: keypoints (default sift; disk and aliked need "
                             "the 'learned' extra)")
    parser.add_argument("--n-features", type=int, default=None,
                        help="images: suites: keypoints per image (default 2000)")
    parser.add_argument("--matcher", choices=MATCHERS, default=None,
                        help="images: suites: nn, ratio (Lowe, --ratio or 0.8), mutual or "
                             "lightglue (disk / aliked); default: nearest neighbour with "
                             "--ratio / --mutual")
    parser.add_argument("--methods", default=None,
                        help=f"comma list of {','.join(METHODS)} (default: all; BCLNet "
                             "methods are skipped when no weights are available)")
    parser.add_argument("--threshold", type=float, default=1.0,
                        help="inlier threshold in pixels (default 1.0)")
    parser.add_argument("--limit", type=int, default=None,
                        help="first LIMIT pairs of the suite (synthetic suites interleave "
                             "their buckets)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch and OpenCV threads (default 1)")
    parser.add_argument("--prob", type=float, default=0.999, help="RANSAC confidence")
    parser.add_argument("--max-iters", type=int, default=1000,
                        help="RANSAC iterations (default 1000, as cv2.findEssentialMat)")
    parser.add_argument("--weights", default=None,
                        help="BCLNet weights file or shipped name such as v2 (default: "
                             "$BCLFILTER_WEIGHTS or the shipped default)")
    parser.add_argument("--random-weights", action="store_true",
                        help="if no weights are available, run BCLNet with random weights "
                             "(rows are labelled RANDOM WEIGHTS)")
    parser.add_argument("--device", default="cpu", help="device of the network (default cpu)")
    parser.add_argument("--json", default=None, metavar="PATH", help="write the results here")
    parser.add_argument("--markdown", default=None, metavar="PATH",
                        help="also write the printed tables here")
    parser.add_argument("--plot", default=None, metavar="PATH",
                        help="PNG of mAP5 / AUC5 against the inlier ratio")
    parser.add_argument("--no-cache", action="store_true",
                        help="regenerate the suite instead of using the cache")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _resolve_model(args, methods: list[str], explicit: bool):
    """``(model, random, weights, methods)``, or an int exit code on a fatal problem."""
    if not any(METHODS[m].uses_model for m in methods):
        return None, False, None, methods
    import torch

    from bclfilter.model import BCLNet, BCLNetConfig
    from bclfilter.weights import WeightsError, default_weights_path, load_model

    path = args.weights
    try:
        model = load_model(path, device=args.device)
        return model, False, str(path or default_weights_path()), methods
    except WeightsError as exc:
        if path is not None:
            _say(f"bclfilter bench: error: --weights {path}: {exc}")
            return 2
        if args.random_weights:
            _say("=" * 78)
            _say(f"WARNING: no BCLNet weights available ({exc}).")
            _say(f"WARNING: running BCLNet with RANDOM weights: rows are labelled "
                 f"'{RANDOM_WEIGHTS_LABEL}' and say nothing about the method.")
            _say("=" * 78)
            torch.manual_seed(0)
            model = BCLNet(BCLNetConfig()).eval().to(args.device)
            return model, True, None, methods
        bcl = [m for m in methods if METHODS[m].uses_model]
        if explicit:
            _say(f"bclfilter bench: error: {bcl} need BCLNet weights, and none are available "
                 f"({exc}). Pass --weights PATH, set $BCLFILTER_WEIGHTS, or add "
                 "--random-weights for a smoke run.")
            return 2
        _say(f"bclfilter bench: skipping {bcl}: no BCLNet weights available ({exc}); pass "
             "--weights PATH or --random-weights.")
        return None, False, None, [m for m in methods if not METHODS[m].uses_model]


def run_from_args(args: argparse.Namespace) -> int:
    """Run the benchmark for parsed :func:`add_arguments` options; returns the exit code."""
    import cv2
    import torch

    from bclfilter.bench.suites import load_suite

    explicit = args.methods is not None
    methods = [m.strip() for m in (args.methods or ",".join(DEFAULT_METHODS)).split(",")
               if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        _say(f"bclfilter bench: error: unknown method(s) {unknown or methods}; choose from "
             f"{','.join(METHODS)}")
        return 2
    if args.threads < 1:
        _say(f"bclfilter bench: error: --threads must be >= 1, got {args.threads}")
        return 2
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    if "poselib" in methods:
        try:
            import poselib  # noqa: F401
        except ImportError:
            _say("bclfilter bench: skipping poselib: PoseLib is not installed (pip install "
                 "'bclfilter[poselib]', i.e. poselib==2.0.5)")
            methods.remove("poselib")
    resolved = _resolve_model(args, methods, explicit)
    if isinstance(resolved, int):
        return resolved
    model, random_weights, weights, methods = resolved
    if not methods:
        _say("bclfilter bench: error: no method left to run")
        return 2
    try:
        suite = load_suite(args.suite, limit=args.limit, cache=not args.no_cache,
                           progress=not args.no_progress, gaps=getattr(args, "gaps", None),
                           ratio=getattr(args, "ratio", None),
                           mutual=getattr(args, "mutual", False),
                           features=getattr(args, "features", "sift"),
                           matcher=getattr(args, "matcher", None),
                           n_features=getattr(args, "n_features", None))
    except (ValueError, FileNotFoundError, ImportError) as exc:
        _say(f"bclfilter bench: error: {exc}")
        return 2
    if len(suite) == 0:
        _say(f"bclfilter bench: error: suite {args.suite} has no pairs (limit {args.limit})")
        return 2
    gen = suite.info.get("seconds_per_generated_pair")
    if gen is not None:
        _say(f"generated {suite.info['generated']} pairs of {suite.name} in "
             f"{suite.info['generation_seconds']:.1f} s ({gen:.3f} s per pair); cached in "
             f"{suite.info['cache_path']}")
    result = run_bench(suite, methods, model=model, threshold_px=args.threshold, prob=args.prob,
                       max_iters=args.max_iters, random_weights=random_weights,
                       weights=weights, progress=not args.no_progress)
    result["environment"]["threads"] = args.threads
    result["command"] = " ".join(sys.argv)
    text = format_markdown(result)
    print(text, end="", flush=True)
    if result["errors"]:
        for m, e in result["errors"].items():
            _say(f"note: {result['labels'][m]} failed on {e['count']} pairs; first: {e['first']}")
    for opt, write in (("json", lambda p: Path(p).write_text(json.dumps(result, indent=1))),
                       ("markdown", lambda p: Path(p).write_text(text)),
                       ("plot", lambda p: plot_results(result, p))):
        dest = getattr(args, opt)
        if dest:
            Path(dest).parent.mkdir(parents=True, exist_ok=True)
            write(dest)
            _say(f"wrote {dest}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bclfilter.bench.runner",
                                     description=__doc__.strip().splitlines()[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
