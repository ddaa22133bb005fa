"""The pipeline's tuning, as one frozen object (``PipelineConfig``).

Every field has the measured default; ``docs/decisions.md`` gives the measurement behind each.
A caller (a benchmark, an ablation) passes ``PipelineConfig(small_n=64)`` instead of editing
module state, so two configurations can run side by side in one process.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

__all__ = ["CANDIDATES", "DEFAULT_BACKEND", "PipelineConfig"]

#: The default estimator behind the network's ranking, and what the fallback runs when no
#: estimator was named.
DEFAULT_BACKEND = "POSELIB"
#: The choices of which points a refinement backend sees (``estimate_normalized``).
CANDIDATES = ("auto", "top", "kept", "verified", "union", "all")


@dataclass(frozen=True)
class PipelineConfig:
    """Knobs of ``bclfilter.pipeline`` (all counts are correspondences, ratios of ``N``).

    Unknown keys raise ``TypeError`` (a frozen dataclass); out-of-range values ``ValueError``.
    """

    #: Fewest verified inliers an accepted estimate has (the five-point minimum).
    min_inliers: int = 5
    #: Fewest points handed to a refinement backend before the kept set is used instead.
    min_candidates: int = 16
    #: "top" candidates: ``max(N/4, min(N, top_min), top_verified * V)`` best-ranked points,
    #: ``V`` the points the network's verification accepts.
    top_min: int = 400
    top_verified: float = 1.25
    #: Below this N the estimator sees all points in the network's order and a plain run
    #: competes with the guided one.
    small_n: int = 100
    #: PoseLib's iteration bound behind the network: ``max(max_iters, poselib_max_iters)``.
    poselib_max_iters: int = 10_000
    #: ... and at least ``guided_min_iters`` before PoseLib's dynamic stop may end it
    #: (``None``: PoseLib's own 1000). On a well-ranked subset the stop would come after
    #: tens of iterations; the minimum is most of the guided stage's time. A PoseLib backend
    #: object passed as ``refine`` with its own ``min_iters`` keeps that.
    guided_min_iters: int | None = None
    #: Guided-model inlier ratio from which a plain run competes ("any sampler succeeds").
    high_inlier_ratio: float = 0.6
    #: Guided-model inlier ratio below which it is suspect; a plain run (PoseLib at
    #: ``plain_max_iters``) replaces it only with a better MSAC score and at least
    #: ``low_ratio_margin`` times its inliers.
    low_inlier_ratio: float = 0.05
    low_ratio_margin: float = 1.5
    plain_max_iters: int = 100_000
    #: For a suspect guided model, PoseLib also runs on the best-ranked ``N/d`` points for
    #: each ``d`` (at least ``narrow_min``); ``()`` turns it off.
    narrow_divisors: tuple[int, ...] = (8, 16)
    narrow_min: int = 64
    #: The final refit on all points: rounds of PoseLib's Sampson bundle adjustment, Cauchy
    #: loss at ``refit_scale * threshold``.
    refit_rounds: int = 2
    refit_scale: float = 0.25
    #: Clean-input shortcut of the default path (PoseLib behind the network): PoseLib first
    #: runs on all points with at least ``clean_min_iters`` iterations; where its model's
    #: inlier ratio reaches ``clean_inlier_ratio`` the network is skipped and that model
    #: (refitted) is the answer (``selection["kept"] == "plain"``, reason ``clean input``).
    #: ``None`` turns it off. At 0.6 it changes no pose on the measured suites and makes a
    #: LightGlue pair cost what PoseLib costs (``docs/decisions.md``).
    clean_inlier_ratio: float | None = 0.6
    clean_min_iters: int = 50
    #: ... and at most ``clean_max_iters``: 17 iterations find an 80 %-inlier model with
    #: probability 0.999, so on a set that is not clean the attempt stays cheap.
    clean_max_iters: int = 100
    #: Most points the network sees: above it, the network runs on an evenly spread subset
    #: of this many (``network_subset``), and every point is ranked by its epipolar distance
    #: under the subset's E, as the full-size verification ranks them anyway. The network's
    #: time grows faster than N (its k-NN searches visit N^2 pairs); ``None`` sees all.
    network_max_points: int | None = None
    #: torch threads of the network's forward on CPU (``bclfilter.threads``): ``"auto"``
    #: (the caller's ``torch.get_num_threads()``, capped by the cores other processes leave
    #: free when it starts), an integer >= 1, or ``None`` (torch's count as it is).
    threads: int | str | None = "auto"

    def __post_init__(self):
        counts = ("min_inliers", "min_candidates", "top_min", "small_n", "poselib_max_iters",
                  "plain_max_iters", "narrow_min", "refit_rounds")
        for name in counts:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"PipelineConfig.{name} must be an integer >= 0, got {v!r}")
        for name in ("top_verified", "high_inlier_ratio", "low_inlier_ratio",
                     "low_ratio_margin", "refit_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ValueError(f"PipelineConfig.{name} must be a number >= 0, got {v!r}")
        c = self.clean_inlier_ratio
        if c is not None and (isinstance(c, bool) or not isinstance(c, (int, float))
                              or not 0 < c <= 1):
            raise ValueError(f"PipelineConfig.clean_inlier_ratio must be a number in (0, 1] or "
                             f"None, got {c!r}")
        for name in ("clean_min_iters", "clean_max_iters"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PipelineConfig.{name} must be an integer >= 1, got {v!r}")
        g = self.guided_min_iters
        if g is not None and (isinstance(g, bool) or not isinstance(g, int) or g < 1):
            raise ValueError(f"PipelineConfig.guided_min_iters must be an integer >= 1 or None, "
                             f"got {g!r}")
        m = self.network_max_points
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 64):
            raise ValueError(f"PipelineConfig.network_max_points must be an integer >= 64 or "
                             f"None, got {m!r}")
        t = self.threads
        if not (t is None or t == "auto" or (isinstance(t, int) and not isinstance(t, bool)
                                             and t >= 1)):
            raise ValueError(f"PipelineConfig.threads must be 'auto', an integer >= 1 or None, "
                             f"got {t!r}")
        divisors = tuple(self.narrow_divisors)
        if any(isinstance(d, bool) or not isinstance(d, int) or d < 2 for d in divisors):
            raise ValueError("PipelineConfig.narrow_divisors must be integers >= 2, got "
                             f"{self.narrow_divisors!r}")
        object.__setattr__(self, "narrow_divisors", divisors)

    def replace(self, **changes) -> "PipelineConfig":
        """A copy with ``changes`` applied (unknown keys raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)
