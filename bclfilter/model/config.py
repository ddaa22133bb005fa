"""BCLNet configuration: a frozen dataclass that refuses unknown keys."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping


#: Sane upper bounds (far above the paper's values) so that a bad config fails with a
#: ValueError instead of trying to allocate gigabytes.
LIMITS = {"channels": 1024, "clusters": 4096, "knn": 128, "groups": 128, "heads": 64,
          "reduction": 1024}


def _check_ranges(cfg) -> None:
    """Types and ranges of every field (ValueError / TypeError naming the field)."""
    def whole(name, v):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) and not (
                isinstance(v, numbers.Real) and math.isfinite(v) and float(v).is_integer()):
            raise TypeError(f"BCLNetConfig.{name} must be a whole number, got "
                            f"{type(v).__name__} {v!r}")
        iv = int(v)
        top = LIMITS[name.split("[")[0]]
        if not 1 <= iv <= top:
            raise ValueError(f"BCLNetConfig.{name} must lie in [1, {top}], got {v!r}")
        return iv

    for name in ("channels", "clusters", "heads", "reduction"):
        whole(name, getattr(cfg, name))
    if int(cfg.channels) % 4 != 0:
        raise ValueError(f"BCLNetConfig.channels must be a multiple of 4, got {cfg.channels}")
    for name in ("knn", "groups"):
        v = getattr(cfg, name)
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 2:
            raise ValueError(f"BCLNetConfig.{name} needs one entry per pruning module (2), "
                             f"got {v!r}")
        for i, k in enumerate(v):
            whole(f"{name}[{i}]", k)
    for name in ("ratio", "inlier_threshold"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise TypeError(f"BCLNetConfig.{name} must be a finite real number, got "
                            f"{type(v).__name__} {v!r}")
        if v <= 0:
            raise ValueError(f"BCLNetConfig.{name} must be positive, got {v!r}")


@dataclass(frozen=True)
class BCLNetConfig:
    """Hyper-parameters of BCLNet (paper defaults; the official outdoor checkpoint).

    Attributes:
        channels: feature width C of every block (128).
        clusters: clusters of the Order-Aware pooling (150 outdoor / 250 indoor). It fixes the
            size of a BatchNorm over clusters, so it must match the checkpoint.
        knn: k of the k-NN graphs in pruning module 0 and 1 ((9, 6)).
        groups: groups of the annular (grouped graph) convolution per module ((3, 2)); the k
            neighbours, in distance order, form ``groups`` groups of ``k // groups``.
        ratio: fraction of correspondences each pruning module keeps (0.5).
        heads: attention heads of BCMA (4).
        reduction: channel reduction r of the BCR global branch (4).
        inlier_threshold: symmetric epipolar distance (normalised coordinates) below which the
            full-size verification calls a correspondence an inlier (1e-4).
    """

    channels: int = 128
    clusters: int = 150
    knn: tuple[int, int] = (9, 6)
    groups: tuple[int, int] = (3, 2)
    ratio: float = 0.5
    heads: int = 4
    reduction: int = 4
    inlier_threshold: float = 1e-4

    def __post_init__(self) -> None:
        _check_ranges(self)  # before anything is built from these numbers
        object.__setattr__(self, "knn", tuple(int(k) for k in self.knn))
        object.__setattr__(self, "groups", tuple(int(g) for g in self.groups))
        if len(self.knn) != 2 or len(self.groups) != 2:
            raise ValueError(f"knn and groups need one entry per pruning module (2), "
                             f"got knn={self.knn}, groups={self.groups}")
        for k, g in zip(self.knn, self.groups):
            if g < 1 or k % g != 0:
                raise ValueError(f"k={k} must be a multiple of groups={g}")
        if self.channels % self.heads != 0:
            raise ValueError(f"channels={self.channels} must be divisible by heads={self.heads}")
        if self.channels % self.reduction != 0:
            raise ValueError(f"channels={self.channels} must be divisible by "
                             f"reduction={self.reduction}")
        if not 0.0 < self.ratio < 1.0:
            raise ValueError(f"ratio must lie in (0, 1), got {self.ratio}")
        if self.clusters < 1:
            raise ValueError(f"clusters must be positive, got {self.clusters}")

    @classmethod
    def outdoor(cls, **overrides: Any) -> "BCLNetConfig":
        """The outdoor (YFCC100M) configuration: 150 clusters."""
        return cls.from_dict({"clusters": 150, **overrides})

    @classmethod
    def indoor(cls, **overrides: Any) -> "BCLNetConfig":
        """The indoor (SUN3D) configuration: 250 clusters."""
        return cls.from_dict({"clusters": 250, **overrides})

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "BCLNetConfig":
        """Build a config from a mapping; unknown keys raise ``ValueError`` naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown BCLNetConfig keys {unknown}; expected a subset of "
                             f"{sorted(known)}")
        return cls(**dict(values))

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (tuples as lists), for checkpoints and model cards."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    @property
    def min_correspondences(self) -> int:
        """Smallest N the network accepts.

        Module 0 needs N >= k0 for its k-NN graph, module 1 needs floor(N * ratio) >= k1, and
        the weighted eight-point needs at least 8 of the floor(floor(N * ratio) * ratio) points
        it keeps. Returns the smallest N satisfying all three (32 for the defaults).
        """
        n = 1
        while True:
            n1 = int(n * self.ratio)
            n2 = int(n1 * self.ratio)
            if n >= self.knn[0] and n1 >= self.knn[1] and n2 >= 8:
                return n
            n += 1
