"""What every benchmark suite is made of: ``SuitePair`` (one pair with its ground truth) and
``Suite`` (pairs in order, with bucket labels), the label threshold and the cache location.
Kept apart from ``suites`` (the registry) so that ``images`` can build suites without it."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ASSUMED_FOCAL_PX", "CACHE_ENV_VAR", "INLIER_THRESHOLD", "RATIO_BUCKETS", "Suite",
           "SuitePair", "bucket_of", "cache_dir"]

#: Ground-truth label threshold on ``ys`` (squared symmetric epipolar distance, normalized).
INLIER_THRESHOLD = 1e-4
#: Environment variable overriding the cache directory.
CACHE_ENV_VAR = "BCLFILTER_CACHE"
#: Focal length assumed for a pair whose file has no ``f1s`` / ``f2s``.
ASSUMED_FOCAL_PX = 1000.0
#: Upper edges and labels of the buckets of suites bucketed by their actual inlier ratio.
RATIO_BUCKETS: tuple[tuple[float, str], ...] = (
    (0.075, "<7.5%"), (0.15, "7.5-15%"), (0.30, "15-30%"), (float("inf"), ">=30%"))


@dataclass(eq=False)
class SuitePair:
    """One benchmark pair of ``N`` correspondences.

    Attributes:
        index: position in the suite.
        xs: ``(N, 4)`` float32 normalized ``[x1, y1, x2, y2]``.
        ys: ``(N,)`` float32 squared symmetric epipolar distance under the true ``E``.
        R: ``(3, 3)`` float64 rotation; t: ``(3,)`` float64 unit translation.
        K1, K2: ``(3, 3)`` float64 intrinsics, or None (e.g. an HDF5 file with focals only).
        f1, f2: mean focal length (px) of each camera, or None when unknown.
        inlier_ratio: fraction of ``ys < 1e-4`` (the protocol's labels).
        nominal_ratio: the construction inlier ratio of a synthetic pair, else None.
        bucket: the bucket label.
        ratios, mutuals: ``(N,)`` Lowe ratio / mutual-NN flag (float 0/1), or None.
    """

    index: int
    xs: np.ndarray
    ys: np.ndarray
    R: np.ndarray
    t: np.ndarray
    K1: np.ndarray | None
    K2: np.ndarray | None
    f1: float | None
    f2: float | None
    inlier_ratio: float
    bucket: str
    nominal_ratio: float | None = None
    ratios: np.ndarray | None = None
    mutuals: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.xs.shape[0])

    @property
    def gt_inliers(self) -> np.ndarray:
        """``(N,)`` bool ground-truth labels ``ys < 1e-4``."""
        return self.ys < INLIER_THRESHOLD

    @property
    def has_focal(self) -> bool:
        return self.f1 is not None and self.f2 is not None

    def threshold_normalized(self, threshold_px: float) -> float:
        """A pixel threshold in normalized units: ``threshold_px / mean(f1, f2)``.

        Without focal lengths: ``threshold_px / ASSUMED_FOCAL_PX``.
        """
        if not self.has_focal:
            return float(threshold_px) / ASSUMED_FOCAL_PX
        return float(threshold_px) / (0.5 * (self.f1 + self.f2))


def bucket_of(ratio: float, buckets: Sequence[tuple[float, str]] = RATIO_BUCKETS) -> str:
    """The label of the first bucket whose upper edge exceeds ``ratio``."""
    for edge, label in buckets:
        if ratio < edge:
            return label
    return buckets[-1][1]


@dataclass
class Suite:
    """Pairs of one suite, in suite order, with their bucket labels.

    Attributes:
        name: e.g. ``"synthetic-v1"`` or ``"h5:/path/file.hdf5"``.
        description: one line.
        buckets: bucket labels in display order (buckets without pairs are kept).
        pairs: the pairs.
        info: generation / cache details (``cache_path``, ``from_cache``, ``generated``,
            ``generation_seconds``, ``seconds_per_generated_pair``).
    """

    name: str
    description: str
    buckets: tuple[str, ...]
    pairs: list[SuitePair]
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.pairs)

    def __iter__(self):
        return iter(self.pairs)

    def by_bucket(self) -> dict[str, list[SuitePair]]:
        """Pairs per bucket label, in ``buckets`` order (empty buckets included)."""
        out: dict[str, list[SuitePair]] = {b: [] for b in self.buckets}
        for p in self.pairs:
            out.setdefault(p.bucket, []).append(p)
        return out


def cache_dir() -> Path:
    """``$BCLFILTER_CACHE`` or ``~/.cache/bclfilter``."""
    env = os.environ.get(CACHE_ENV_VAR)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "bclfilter"
