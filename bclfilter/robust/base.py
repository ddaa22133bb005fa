"""The interface every backend implements (``EssentialBackend``), what it returns
(``EssentialEstimate``), and the checks they share. Points and threshold are normalized
(``K^-1 [u, v, 1]``); a numerical failure is an ``ok=False`` estimate, never an exception."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["EssentialBackend", "EssentialEstimate", "check_order", "check_points", "failure"]


@dataclass
class EssentialEstimate:
    """What a backend returns for one pair of ``N`` correspondences.

    Attributes:
        E: ``(3, 3)`` float64 essential matrix (``x2^T E x1 = 0``), or ``None`` on failure.
        inliers: ``(N,)`` bool, the backend's own inlier set (all False on failure).
        backend: the backend's name.
        ok: False when the backend failed or found no model.
        error: why it failed, else None.
        seconds: wall time of the call.
        R, t: ``(3, 3)`` and unit ``(3,)`` relative pose (``X2 = R X1 + t``) when the backend
            estimates a pose (PoseLib), else ``None``.
        iterations: RANSAC iterations the backend reports, or ``None``.
    """

    E: np.ndarray | None
    inliers: np.ndarray
    backend: str
    ok: bool
    error: str | None
    seconds: float
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    iterations: int | None = None


class EssentialBackend(Protocol):
    name: str

    def estimate(self, x1: np.ndarray, x2: np.ndarray, threshold: float, *,
                 prob: float = 0.999, max_iters: int = 1000,
                 order: np.ndarray | None = None) -> EssentialEstimate:
        """``x1``, ``x2``: ``(N, 2)`` normalized points; ``threshold`` in normalized units;
        ``order``: optional ``(N,)`` quality ranking (best first) for samplers that use it."""
        ...


def check_points(x1, x2) -> tuple[np.ndarray, np.ndarray]:
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if x1.ndim != 2 or x1.shape[1] != 2 or x1.shape != x2.shape:
        raise ValueError(f"expected x1 and x2 of the same shape (N, 2), got {x1.shape} and "
                         f"{x2.shape}")
    return np.ascontiguousarray(x1), np.ascontiguousarray(x2)


def failure(name: str, n: int, error: str, t0: float) -> EssentialEstimate:
    return EssentialEstimate(None, np.zeros(n, bool), name, False, error,
                             time.perf_counter() - t0)


def check_order(order, n: int) -> np.ndarray:
    """``order`` (a ranking, best first) as an ``(n,)`` int64 permutation of ``range(n)``."""
    perm = np.asarray(order, dtype=np.int64)
    if perm.shape != (n,) or not np.array_equal(np.sort(perm), np.arange(n)):
        raise ValueError(f"order must be a permutation of range({n})")
    return perm
