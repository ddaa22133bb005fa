"""Evaluation metrics of the BCLNet / OANet protocol, as pure numpy functions.

Notation: ``N`` correspondences in one image pair, ``M`` image pairs in a test set.
Every value returned is a plain Python ``float`` and every rate is a fraction in [0, 1]
(papers print them multiplied by 100).

Two different "pose accuracy" summaries live here; do not mix them up when comparing numbers:

* :func:`pose_map` is what the BCLNet / OANet / CLNet papers call **mAP** (their code calls it
  "auc"): the mean, over 5-degree bins, of the cumulative accuracy histogram. The headline
  "mAP5" of the BCLNet paper is this number.
* :func:`pose_auc` is the trapezoidal **AUC** of the recall-vs-error curve used by
  SuperGlue / LoFTR / LightGlue-style papers. It is a different number (usually lower than mAP
  at the same threshold for the same errors) and is not what the BCLNet paper reports.

Failed pose estimates are passed as NaN errors and scored as failures (err_R = 180 degrees,
err_t = 90 degrees), as in the reference protocol.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

__all__ = [
    "FAILED_ERR_R_DEG",
    "FAILED_ERR_T_DEG",
    "MAP_BIN_EDGES_DEG",
    "classification_prf",
    "cumulative_pose_accuracy",
    "mean_prf",
    "pose_auc",
    "pose_map",
    "summarize",
]

#: Rotation error (degrees) given to a failed estimate.
FAILED_ERR_R_DEG = 180.0
#: Translation-direction error (degrees) given to a failed estimate (sign of t is ignored).
FAILED_ERR_T_DEG = 90.0
#: Histogram edges of the protocol's mAP: [0, 5, 10, 15, 20, 25, 30] degrees.
MAP_BIN_EDGES_DEG = np.arange(7) * 5.0


# --------------------------------------------------------------------------- helpers


def _as_1d(values, name: str, dtype=np.float64) -> np.ndarray:
    """``values`` as a 1-D array, or a ValueError naming expected vs actual shape."""
    arr = np.asarray(values, dtype=dtype)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of shape (M,), got shape {arr.shape}")
    return arr


def _check_same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape[0] != b.shape[0]:
        raise ValueError(
            f"{name_a} and {name_b} must have the same length: "
            f"got {name_a} shape {a.shape} and {name_b} shape {b.shape}"
        )


def _check_non_negative(arr: np.ndarray, name: str) -> None:
    if np.any(arr < 0):  # NaN compares False, so it passes here and is handled by the caller
        raise ValueError(f"{name}: angular errors must be >= 0 degrees, got min {np.nanmin(arr)}")


def _fill_failures(err_R_deg, err_t_deg) -> tuple[np.ndarray, np.ndarray]:
    """Validated (M,) float64 copies of the errors, NaN replaced by 180 / 90 degrees."""
    err_R = _as_1d(err_R_deg, "err_R_deg").copy()
    err_t = _as_1d(err_t_deg, "err_t_deg").copy()
    _check_same_length(err_R, err_t, "err_R_deg", "err_t_deg")
    if err_R.shape[0] == 0:
        raise ValueError("need at least one pair, got err_R_deg and err_t_deg of length 0")
    _check_non_negative(err_R, "err_R_deg")
    _check_non_negative(err_t, "err_t_deg")
    err_R[np.isnan(err_R)] = FAILED_ERR_R_DEG
    err_t[np.isnan(err_t)] = FAILED_ERR_T_DEG
    return err_R, err_t


# --------------------------------------------------------------------------- classification


def classification_prf(pred_inlier, gt_inlier) -> tuple[float, float, float]:
    """Precision, recall and F1 of the inlier classification of one image pair.

    Args:
        pred_inlier: (N,) bool (or 0/1) predicted inliers. In the protocol this is the
            full-size verification (symmetric epipolar distance < 1e-4 under E_hat), not the
            network logits.
        gt_inlier: (N,) bool (or 0/1) ground-truth inliers.

    Returns:
        ``(precision, recall, f1)`` as floats in [0, 1], with
        P = |pred & gt| / |pred|, R = |pred & gt| / |gt|, F = 2PR / (P + R).

    The 0/0 cases (the reference code returns NaN there) follow these conventions:

    * nothing predicted and gt inliers exist: P = 0 (a filter that rejects everything is
      not rewarded), hence R = 0 and F = 0;
    * nothing predicted and no gt inliers (this includes N = 0): P = 1 and R = 1, so F = 1
      (rejecting everything was exactly right);
    * points predicted but no gt inliers: P = 0 as computed, R = 1 (nothing to find, so
      nothing was missed), F = 0;
    * P + R = 0 (no true positive): F = 0.

    Raises:
        ValueError: if an input is not 1-D or the lengths differ.
    """
    pred = _as_1d(pred_inlier, "pred_inlier", dtype=bool)
    gt = _as_1d(gt_inlier, "gt_inlier", dtype=bool)
    _check_same_length(pred, gt, "pred_inlier", "gt_inlier")

    n_pred = int(pred.sum())
    n_gt = int(gt.sum())
    n_tp = int(np.logical_and(pred, gt).sum())

    if n_pred > 0:
        precision = n_tp / n_pred
    else:
        precision = 1.0 if n_gt == 0 else 0.0
    recall = n_tp / n_gt if n_gt > 0 else 1.0
    denom = precision + recall
    f1 = 2.0 * precision * recall / denom if denom > 0 else 0.0
    return float(precision), float(recall), float(f1)


def mean_prf(per_pair: Iterable[Sequence[float]]) -> dict[str, float]:
    """Average per-pair precision / recall / F1 over pairs, as the protocol reports them.

    Args:
        per_pair: M triples ``(precision, recall, f1)``, e.g. from :func:`classification_prf`;
            anything convertible to an (M, 3) array.

    Returns:
        ``{"precision", "recall", "f1"}``: the arithmetic mean of each column. The reported F
        is the mean of per-pair F values, not the F of the mean P and R.

    Raises:
        ValueError: if there is no pair or the input is not (M, 3).
    """
    rows = list(per_pair)
    if not rows:
        raise ValueError("per_pair: need at least one pair, got 0")
    try:
        arr = np.asarray(rows, dtype=np.float64)
    except ValueError as exc:  # ragged rows
        raise ValueError(f"per_pair: expected shape (M, 3) of (P, R, F) triples ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"per_pair: expected shape (M, 3) of (P, R, F) triples, got {arr.shape}")
    p, r, f = arr.mean(axis=0)
    return {"precision": float(p), "recall": float(r), "f1": float(f)}


# --------------------------------------------------------------------------- pose: protocol mAP


def cumulative_pose_accuracy(err_R_deg, err_t_deg) -> np.ndarray:
    """Cumulative pose accuracy over the protocol's 5-degree bins.

    Args:
        err_R_deg: (M,) rotation errors in degrees, NaN for a failed estimate (scored 180).
        err_t_deg: (M,) translation-direction errors in degrees, NaN for a failed estimate
            (scored 90).

    Returns:
        (6,) float64 ``acc`` where ``acc[k]`` is the fraction of pairs whose
        ``e = max(err_R, err_t)`` falls in ``[0, 5 * (k + 1))``, except that the last bin is
        closed: ``acc[5]`` counts ``e`` in ``[0, 30]``. This is exactly
        ``np.cumsum(np.histogram(e, MAP_BIN_EDGES_DEG)[0] / M)``: ``np.histogram`` puts a value
        equal to an inner edge (5, 10, ...) into the upper bin, includes 30 in the last bin,
        and drops values above 30 (they count in the denominator M only).

    Raises:
        ValueError: on non-1-D input, different lengths, no pair, or a negative error.
    """
    err_R, err_t = _fill_failures(err_R_deg, err_t_deg)
    e = np.maximum(err_R, err_t)
    hist, _ = np.histogram(e, MAP_BIN_EDGES_DEG)
    return np.cumsum(hist.astype(np.float64) / e.shape[0])


def pose_map(err_R_deg, err_t_deg) -> dict[str, float]:
    """The protocol's pose "mAP" (what the BCLNet paper reports), at 5, 10 and 20 degrees.

    With ``acc = cumulative_pose_accuracy(err_R_deg, err_t_deg)`` (see there for the exact bin
    semantics, copied from ``np.histogram``): ``mAP5 = acc[0]``, ``mAP10 = mean(acc[:2])``,
    ``mAP20 = mean(acc[:4])``. This is a mean of cumulative accuracies over 5-degree bins, NOT
    the trapezoidal AUC of :func:`pose_auc`.

    Args:
        err_R_deg: (M,) rotation errors in degrees, NaN for a failed estimate (scored 180).
        err_t_deg: (M,) translation-direction errors in degrees, NaN for a failed estimate
            (scored 90).

    Returns:
        ``{"mAP5", "mAP10", "mAP20"}`` as fractions in [0, 1].

    Raises:
        ValueError: on non-1-D input, different lengths, no pair, or a negative error.
    """
    acc = cumulative_pose_accuracy(err_R_deg, err_t_deg)
    return {
        "mAP5": float(acc[0]),
        "mAP10": float(np.mean(acc[:2])),
        "mAP20": float(np.mean(acc[:4])),
    }


# --------------------------------------------------------------------------- pose: SuperGlue AUC


def _threshold_key(t: float) -> str:
    return f"AUC{t:g}"


def pose_auc(errors_deg, thresholds: Sequence[float] = (5, 10, 20)) -> dict[str, float]:
    """Trapezoidal AUC of the pose recall-vs-error curve (SuperGlue-style), NOT the protocol mAP.

    This is the metric of SuperGlue / LoFTR / LightGlue-style papers, computed the way their
    reference code does: sort the M errors, recall at the i-th smallest error is (i + 1) / M,
    prepend the point (0, 0), keep the curve points with error < threshold, close the curve at
    the threshold with the last recall reached (the curve is flat from the last error below the
    threshold up to the threshold), integrate with the trapezoidal rule and divide by the
    threshold. Consequently an error exactly equal to the threshold does not count.
    For the protocol's "mAP" (what BCLNet reports) use :func:`pose_map`.

    Args:
        errors_deg: (M,) pose errors in degrees, usually ``max(err_R, err_t)`` per pair;
            NaN (failed estimate) is treated as an infinitely large error.
        thresholds: positive thresholds in degrees.

    Returns:
        ``{"AUC5", "AUC10", "AUC20"}`` (one key ``f"AUC{t:g}"`` per threshold), each in [0, 1].

    Raises:
        ValueError: on non-1-D input, no pair, a negative error, or a non-positive threshold.
    """
    errors = _as_1d(errors_deg, "errors_deg").copy()
    if errors.shape[0] == 0:
        raise ValueError("errors_deg: need at least one pair, got length 0")
    _check_non_negative(errors, "errors_deg")
    errors[np.isnan(errors)] = np.inf
    thr = np.asarray(thresholds, dtype=np.float64)
    if thr.ndim != 1 or thr.shape[0] == 0:
        raise ValueError(f"thresholds: expected a non-empty 1-D sequence, got shape {thr.shape}")
    if not np.all(np.isfinite(thr) & (thr > 0)):
        raise ValueError(f"thresholds: must be finite and > 0, got {thr.tolist()}")

    m = errors.shape[0]
    err = np.concatenate([[0.0], np.sort(errors)])
    rec = np.concatenate([[0.0], np.arange(1, m + 1, dtype=np.float64) / m])
    out: dict[str, float] = {}
    for t in thr:
        k = int(np.searchsorted(err, t, side="left"))  # curve points with error < t; k >= 1
        x = np.concatenate([err[:k], [t]])
        y = np.concatenate([rec[:k], [rec[k - 1]]])
        area = float(np.sum(np.diff(x) * (y[1:] + y[:-1]) * 0.5))
        out[_threshold_key(float(t))] = area / float(t)
    return out


# --------------------------------------------------------------------------- summary


_PRF_KEYS = ("precision", "recall", "f1")


def summarize(records: Iterable[Mapping]) -> dict[str, float]:
    """Combine per-pair results into one summary dict.

    Args:
        records: M mappings (one per pair) with

            * ``"err_R"``, ``"err_t"``: rotation / translation-direction error in degrees,
              NaN for a failed estimate (required);
            * either ``"precision"``, ``"recall"``, ``"f1"`` (floats), or ``"pred_inlier"`` and
              ``"gt_inlier"`` ((N,) bool arrays, scored with :func:`classification_prf`);
              optional, but all records must then provide them.

    Returns:
        A dict with ``num_pairs``; ``mAP5``, ``mAP10``, ``mAP20`` (:func:`pose_map`, the
        protocol metric); ``AUC5``, ``AUC10``, ``AUC20`` (:func:`pose_auc` on
        ``max(err_R, err_t)``, the SuperGlue-style metric); ``median_err_R`` and
        ``median_err_t`` in degrees (failures counted as 180 / 90); and ``precision``,
        ``recall``, ``f1`` (:func:`mean_prf`) when the records carry classification results.

    Raises:
        ValueError: if there is no record, a record lacks ``err_R`` / ``err_t``, or only some
            records carry classification results.
    """
    records = list(records)
    if not records:
        raise ValueError("records: need at least one pair, got 0")
    err_R, err_t, prf = [], [], []
    for i, rec in enumerate(records):
        missing = [k for k in ("err_R", "err_t") if k not in rec]
        if missing:
            raise ValueError(f"records[{i}]: missing required key(s) {missing}")
        err_R.append(rec["err_R"])
        err_t.append(rec["err_t"])
        if all(k in rec for k in _PRF_KEYS):
            prf.append(tuple(float(rec[k]) for k in _PRF_KEYS))
        elif "pred_inlier" in rec and "gt_inlier" in rec:
            prf.append(classification_prf(rec["pred_inlier"], rec["gt_inlier"]))
    if prf and len(prf) != len(records):
        raise ValueError(
            f"records: {len(prf)} of {len(records)} records carry classification results "
            "(precision/recall/f1 or pred_inlier/gt_inlier); give them for all or none"
        )

    err_R_arr, err_t_arr = _fill_failures(err_R, err_t)
    out: dict[str, float] = {"num_pairs": len(records)}
    out.update(pose_map(err_R_arr, err_t_arr))
    out.update(pose_auc(np.maximum(err_R_arr, err_t_arr), thresholds=(5, 10, 20)))
    out["median_err_R"] = float(np.median(err_R_arr))
    out["median_err_t"] = float(np.median(err_t_arr))
    if prf:
        out.update(mean_prf(prf))
    return out
