"""Training data v2: a seeded mix of geometric and rendered pairs that covers what photos do.

v1 trained on one geometric preset (outdoor, FOV 40-100 deg, N = 1000, plain-NN inlier
ratios). v2 draws, per pair, one *scenario* of :mod:`bclfilter.bench.synthetic` and one
*matching style*, or a cached rendered pair of :mod:`weights_tools.data.pool` (real SIFT on
rendered textured scenes), and per batch one ``N``:

* cameras: FOV 12-100 deg with log-uniform focal length (a third of the pairs below 25 deg),
  image sizes 480-2000 px (portrait too), principal points up to 12 % off centre;
* scenarios: ``outdoor`` collections, ``indoor_wide`` (wide indoor baselines re-aimed at the
  scene), ``forward`` motion, ``object`` (orbit / turntable around boxes on an empty
  background), ``repeated`` structure (most outliers are locally consistent wrong copies),
  ``low_texture`` (keypoints in a few small blobs), ``rotated`` (in-plane rotation up to
  180 deg); every scenario also rolls camera 2 by up to 15 deg;
* matching styles: ``nn`` (plain nearest neighbour, the paper's protocol, 5-30 % inliers) and
  ``ratio`` (ratio-tested / mutual, 30-95 % inliers, fewer gross outliers, less noise);
  rendered pairs get the same two styles from their SIFT ratios (``nn``: all matches;
  ``ratio``: Lowe ratio below U(0.7, 0.9), topped up with the next-best ratios if fewer than
  ``N`` survive);
* ``N`` log-uniform in 256-4000, shared by the batch;
* optionally (``MixConfig.v1_share``) a share of *v1 replay* pairs: the v1 generator unchanged
  (:class:`SyntheticConfig` defaults: outdoor, FOV 40-100 deg, 640-1280 px), the distribution the
  shipped v1 weights learned and the ``synthetic-v1`` suite tests. Fine-tuning v1 on the v2 mix
  alone lost ground there (docs/failure_analysis.md); replaying it keeps what v1 knew.

Labels are exact: ``ys`` is the squared symmetric epipolar distance under the true ``E``
(normalized coordinates, inlier if ``< 1e-4``), for geometric and rendered pairs alike.
Everything depends only on the ``numpy.random.Generator`` passed in (and, for rendered pairs,
on the pool's content), so a batch sequence is reproducible from the generator state.

Public API: ``MixConfig``, ``SCENARIOS``, ``scenario_config(name, style, n)``,
``sample_v2_batch(rng, batch_size, config, pool=None)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from bclfilter.bench.synthetic import SyntheticConfig, SyntheticGenerationError, generate_pair

__all__ = ["MATCHING_STYLES", "SCENARIOS", "MixConfig", "sample_v2_batch", "scenario_config"]

#: image sizes (w, h) of geometric pairs, 480 to 2000 px on the long side
IMAGE_SIZES = ((480, 360), (640, 480), (800, 600), (1024, 768), (1280, 720), (1280, 960),
               (1600, 1200), (1920, 1080), (2000, 1500))

_COMMON: dict[str, Any] = {
    "image_sizes": IMAGE_SIZES, "portrait_prob": 0.15, "fov_deg_range": (12.0, 100.0),
    "fov_sampling": "log_focal", "principal_offset_frac": 0.12, "inplane_rotation_deg": 15.0,
}

#: geometric scenarios: a scene preset plus overrides of :class:`SyntheticConfig`
SCENARIOS: dict[str, tuple[str, dict[str, Any]]] = {
    # up to 60 deg, not skewed to small angles: real photo pairs re-aim at the scene while
    # moving sideways (Strecha gaps 2-4: median 27 deg; docs/failure_analysis.md)
    "outdoor": ("outdoor", {"max_rotation_deg": 60.0, "rotation_power": 1.0}),
    "indoor_wide": ("indoor", {"baseline_ratio_range": (0.15, 1.2), "fixation_prob": 0.9,
                               "max_rotation_deg": 60.0, "rotation_power": 1.5}),
    "forward": ("outdoor", {"motion_mix": (1.0, 0.0, 0.0), "fixation_prob": 0.1,
                            "baseline_ratio_range": (0.05, 0.5)}),
    "object": ("object", {"orbit_deg_range": (5.0, 70.0)}),
    "repeated": ("outdoor", {"outlier_mix": (0.1, 0.2, 0.7), "patch_size_range": (20, 80)}),
    "low_texture": ("indoor", {"n_clusters_range": (1, 4), "uniform_kp_frac_range": (0.0, 0.05),
                               "cluster_sigma_frac": (0.01, 0.05)}),
    "rotated": ("outdoor", {"inplane_rotation_deg": 180.0}),
}

#: per-style overrides: inlier ratios, outlier mix, keypoint noise
MATCHING_STYLES: dict[str, dict[str, Any]] = {
    "nn": {"inlier_ratio_range": (0.05, 0.30)},
    "ratio": {"inlier_ratio_range": (0.30, 0.95), "outlier_mix": (0.2, 0.4, 0.4),
              "noise_px_range": (0.3, 1.2)},
}


def scenario_config(name: str, style: str, n: int) -> SyntheticConfig:
    """The :class:`SyntheticConfig` of one geometric scenario and matching style at ``N = n``.

    The scenario's own ``outlier_mix`` (``repeated``) wins over the style's.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {sorted(SCENARIOS)}")
    if style not in MATCHING_STYLES:
        raise ValueError(f"unknown matching style {style!r}; expected one of "
                         f"{sorted(MATCHING_STYLES)}")
    preset, overrides = SCENARIOS[name]
    values = {**_COMMON, **MATCHING_STYLES[style], **overrides, "n_points": int(n)}
    return SyntheticConfig.preset(preset, **values)


@dataclass(frozen=True)
class MixConfig:
    """How v2 batches are drawn. Unknown keys raise ``ValueError`` (:meth:`from_dict`)."""

    #: N per batch, log-uniform in this range (inclusive)
    n_range: tuple[int, int] = (256, 4000)
    #: probability that a pair slot is a cached rendered pair (when a pool is given and ready)
    rendered_share: float = 0.5
    #: probability of the ratio-tested matching style (per pair)
    ratio_style_prob: float = 0.4
    #: relative weights of the geometric scenarios, in ``SCENARIOS`` order
    scenario_weights: tuple[float, ...] = (0.25, 0.15, 0.1, 0.15, 0.1, 0.1, 0.15)
    #: Lowe-ratio threshold range of the ``ratio`` style on rendered pairs
    ratio_test_range: tuple[float, float] = (0.7, 0.9)
    #: resampling attempts when a geometric draw fails (SyntheticGenerationError)
    max_attempts: int = 4
    #: probability that a pair slot replays v1's generator (drawn before the rendered / geometric
    #: choice; 0 consumes no random numbers, so older runs resume bit for bit)
    v1_share: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (list, np.ndarray)):
                object.__setattr__(self, f.name, tuple(v))
        lo, hi = self.n_range
        if not (len(self.n_range) == 2 and 8 <= lo <= hi):
            raise ValueError(f"MixConfig.n_range must be (lo, hi) with 8 <= lo <= hi, got "
                             f"{self.n_range}")
        for name in ("rendered_share", "ratio_style_prob", "v1_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MixConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        w = self.scenario_weights
        if len(w) != len(SCENARIOS) or min(w) < 0 or sum(w) <= 0:
            raise ValueError(f"MixConfig.scenario_weights must be {len(SCENARIOS)} non-negative "
                             f"weights for {list(SCENARIOS)} with a positive sum, got {w}")
        a, b = self.ratio_test_range
        if not 0.0 < a <= b <= 1.0:
            raise ValueError(f"MixConfig.ratio_test_range must satisfy 0 < lo <= hi <= 1, got "
                             f"{self.ratio_test_range}")
        if self.max_attempts < 1:
            raise ValueError("MixConfig.max_attempts must be >= 1")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MixConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"MixConfig: unknown key(s) {unknown}; valid keys are {sorted(names)}")
        return cls(**dict(d))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def sample_n(rng: np.random.Generator, n_range: tuple[int, int]) -> int:
    """``N`` log-uniform in ``[lo, hi]`` (integers)."""
    lo, hi = n_range
    return int(min(hi, math.floor(math.exp(rng.uniform(math.log(lo), math.log(hi + 1))))))


def _geometric(rng, cfg: MixConfig, n: int) -> dict:
    names = list(SCENARIOS)
    w = np.asarray(cfg.scenario_weights, np.float64)
    err = None
    for _ in range(cfg.max_attempts):
        name = names[int(rng.choice(len(names), p=w / w.sum()))]
        style = "ratio" if rng.random() < cfg.ratio_style_prob else "nn"
        try:
            p = generate_pair(rng, scenario_config(name, style, n))
        except SyntheticGenerationError as exc:  # e.g. too few visible points: redraw
            err = exc
            continue
        return {"xs": p.xs, "ys": p.ys, "R": p.R, "t": p.t, "source": f"geo:{name}:{style}",
                "f": 0.25 * (p.K1[0, 0] + p.K1[1, 1] + p.K2[0, 0] + p.K2[1, 1])}
    raise SyntheticGenerationError(f"v2 mix: {cfg.max_attempts} geometric draws failed: {err}")


def _v1_replay(rng, n: int) -> dict:
    """One pair of the v1 generator (``SyntheticConfig`` defaults) at ``N = n``."""
    p = generate_pair(rng, SyntheticConfig(n_points=int(n)))
    return {"xs": p.xs, "ys": p.ys, "R": p.R, "t": p.t, "source": "geo:v1:nn",
            "f": 0.25 * (p.K1[0, 0] + p.K1[1, 1] + p.K2[0, 0] + p.K2[1, 1])}


def _select_rendered(rng, rec: dict, cfg: MixConfig, n: int) -> dict:
    """``n`` matches of one pool pair in the chosen matching style."""
    m = len(rec["ys"])
    if rng.random() < cfg.ratio_style_prob:
        style = "ratio"
        thr = rng.uniform(*cfg.ratio_test_range)
        order = np.argsort(rec["ratios"], kind="stable")
        k = max(int(np.sum(rec["ratios"] < thr)), min(n, m))  # top up with the next ratios
        cand = order[:k]
    else:
        style, cand = "nn", np.arange(m)
    if len(cand) >= n:
        sel = rng.choice(cand, size=n, replace=False)
    else:  # fewer matches than N in the whole pair: repeat some (as for short HDF5 pairs)
        sel = np.concatenate([cand, rng.choice(cand, size=n - len(cand), replace=True)])
    sel = rng.permutation(sel)
    return {"xs": rec["xs"][sel], "ys": rec["ys"][sel], "R": rec["R"], "t": rec["t"],
            "source": f"rendered:{rec['scene']}:{style}", "f": rec["f"],
            "repeated": max(0, n - len(cand))}


def sample_v2_batch(rng: np.random.Generator, batch_size: int, config: MixConfig | None = None,
                    pool=None, n: int | None = None) -> dict:
    """One training batch of v2 data.

    Args:
        rng: the generator (consumed; the batch depends only on its state and the pool).
        batch_size: ``B``.
        config: a :class:`MixConfig` (default ``MixConfig()``).
        pool: a :class:`weights_tools.data.pool.PoolReader` (or None: geometric pairs only). Only
            its ``size`` pairs (fixed at its last ``refresh``) are used, never waited for.
        n: force ``N`` (default: drawn from ``config.n_range``).

    Returns:
        ``xs`` (B, N, 4) float32, ``ys`` (B, N) float32, ``R`` (B, 3, 3), ``t`` (B, 3),
        ``E`` (B, 3, 3) float32, ``sources`` list of B strings (``geo:scenario:style``,
        ``geo:v1:nn`` or ``rendered:scene:style``), ``n_rendered`` int, ``n_repeated`` int
        (matches repeated to fill short rendered pairs).
    """
    from bclfilter.bench.synthetic import essential_from_motion

    cfg = config if config is not None else MixConfig()
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    n = sample_n(rng, cfg.n_range) if n is None else int(n)
    size = 0 if pool is None else int(pool.size)
    pairs = []
    for _ in range(int(batch_size)):
        if cfg.v1_share > 0 and rng.random() < cfg.v1_share:
            pairs.append(_v1_replay(rng, n))
        elif size > 0 and rng.random() < cfg.rendered_share:
            pairs.append(_select_rendered(rng, pool.get(int(rng.integers(size))), cfg, n))
        else:
            pairs.append(_geometric(rng, cfg, n))
    E = np.stack([essential_from_motion(p["R"], p["t"]) for p in pairs])
    return {"xs": np.stack([p["xs"] for p in pairs]).astype(np.float32),
            "ys": np.stack([p["ys"] for p in pairs]).astype(np.float32),
            "R": np.stack([p["R"] for p in pairs]), "t": np.stack([p["t"] for p in pairs]),
            "E": E.astype(np.float32), "sources": [p["source"] for p in pairs],
            "n_rendered": sum(p["source"].startswith("rendered") for p in pairs),
            "n_repeated": sum(p.get("repeated", 0) for p in pairs)}
