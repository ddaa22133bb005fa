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


EIGHT_POINTS = ("official", "conditioned")
#: Where the graph convolutions' k-NN graphs come from (``BCLNetConfig.graph``).
GRAPHS = ("per_conv", "shared")

#: Most re-solves ``BCLNetConfig.irls_steps`` may ask for.
IRLS_MAX = 100
#: Largest ``BCLNetConfig.min_kept``.
MIN_KEPT_MAX = 100_000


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
    v = cfg.min_kept
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 0 <= v <= MIN_KEPT_MAX:
        raise ValueError(f"BCLNetConfig.min_kept must be a whole number in [0, {MIN_KEPT_MAX}], "
                         f"got {type(v).__name__} {v!r}")
    v = cfg.irls_steps
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 0 <= v <= IRLS_MAX:
        raise ValueError(f"BCLNetConfig.irls_steps must be a whole number in [0, {IRLS_MAX}], "
                         f"got {type(v).__name__} {v!r}")
    v = cfg.irls_final_threshold
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise TypeError(f"BCLNetConfig.irls_final_threshold must be a finite real number, got "
                        f"{type(v).__name__} {v!r}")
    if not 0 < v <= cfg.inlier_threshold:
        raise ValueError(f"BCLNetConfig.irls_final_threshold must lie in (0, inlier_threshold = "
                         f"{cfg.inlier_threshold!r}], got {v!r}")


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
        min_kept: each pruning module keeps at least ``min(n, min_kept)`` of its ``n`` input
            points (:meth:`kept_sizes`); 0 (the paper, official checkpoints) keeps
            ``floor(n * ratio)`` at every size. A floor M changes nothing where ``N / 4 >= M``
            and keeps more of a small input (ratio-tested matches: N ~ 360 keeps N / 4 ~ 90
            points, too few for the eight-point; docs/decisions.md, "A floor of 256 kept points").
            No parameters.
        heads: attention heads of BCMA (4).
        reduction: channel reduction r of the BCR global branch (4).
        inlier_threshold: symmetric epipolar distance (normalized coordinates) below which the
            full-size verification calls a correspondence an inlier (1e-4).
        eight_point: ``"official"`` (the paper's weighted eight-point on raw normalized
            coordinates; official checkpoints) or ``"conditioned"`` (the same with Hartley's
            weighted normalization per image first: ``geometry.weighted_eight_point(...,
            conditioned=True)``). It has no parameters, so either loads any state dict.
        irls_steps: re-solves of that eight-point after the first, each with the network's
            weights times the verification score under the previous estimate
            (``geometry.reweighted_eight_point``); 0 (the paper, official checkpoints) solves
            once. No parameters either.
        irls_final_threshold: the last re-solve's threshold; the thresholds fall geometrically
            from ``inlier_threshold`` to it over the ``irls_steps`` re-solves
            (:attr:`irls_thresholds`). Must lie in ``(0, inlier_threshold]``.
        graph: ``"per_conv"`` (the paper, official checkpoints): each of a pruning module's
            eight graph convolutions searches the k-NN graph of its own input, 16 searches
            over all N^2 pairs per forward; ``"shared"``: each pruning module searches once,
            on its encoder's output, and its eight graph convolutions share that graph (the
            fast model, ``load_model("fast")``). No parameters: either loads any state dict,
            but weights trained with one are only accurate with it.
    """

    channels: int = 128
    clusters: int = 150
    knn: tuple[int, int] = (9, 6)
    groups: tuple[int, int] = (3, 2)
    ratio: float = 0.5
    min_kept: int = 0
    heads: int = 4
    reduction: int = 4
    inlier_threshold: float = 1e-4
    eight_point: str = "official"
    irls_steps: int = 0
    irls_final_threshold: float = 1e-7
    graph: str = "per_conv"

    def __post_init__(self) -> None:
        _check_ranges(self)
        if self.eight_point not in EIGHT_POINTS:
            raise ValueError(f"BCLNetConfig.eight_point must be one of {EIGHT_POINTS}, got "
                             f"{self.eight_point!r}")  # before anything is built from these numbers
        if self.graph not in GRAPHS:
            raise ValueError(f"BCLNetConfig.graph must be one of {GRAPHS}, got {self.graph!r}")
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
    def irls_thresholds(self) -> tuple[float, ...]:
        """The thresholds of the ``irls_steps`` re-solves: geometric from ``inlier_threshold``
        down to ``irls_final_threshold`` (one step: the final one; none: empty)."""
        k = int(self.irls_steps)
        if k == 0:
            return ()
        if k == 1:
            return (float(self.irls_final_threshold),)
        a, b = math.log(self.inlier_threshold), math.log(self.irls_final_threshold)
        return tuple(math.exp(a + (b - a) * i / (k - 1)) for i in range(k))

    def kept_sizes(self, n: int) -> tuple[int, int]:
        """``(N1, N2)``: the points pruning module 0 and 1 keep of ``N = n`` inputs,
        ``N1 = max(floor(N * ratio), min(N, min_kept))`` and the same rule on ``N1`` for ``N2``."""
        n1 = max(int(n * self.ratio), min(n, self.min_kept))
        return n1, max(int(n1 * self.ratio), min(n1, self.min_kept))

    @property
    def min_correspondences(self) -> int:
        """Smallest N the network accepts.

        Module 0 needs N >= k0 for its k-NN graph, module 1 needs floor(N * ratio) >= k1, and
        the weighted eight-point needs at least 8 of the floor(floor(N * ratio) * ratio) points
        it keeps. Returns the smallest N satisfying all three (32 for the defaults). A
        ``min_kept`` floor would let smaller inputs through (9 points: no pruning at all);
        it is left out on purpose, so that below this N the pipeline's fallback stays what it
        was measured to be (``benchmarks/small_n.py``).
        """
        n = 1
        while True:
            n1 = int(n * self.ratio)
            n2 = int(n1 * self.ratio)
            if n >= self.knn[0] and n1 >= self.knn[1] and n2 >= 8:
                return n
            n += 1
