"""Training data v2 (weights_tools.data.mix and the new SyntheticConfig options it uses)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bclfilter.bench import synthetic as syn
from bclfilter.bench.synthetic import (
    UNIFORM,
    SyntheticConfig,
    generate_pair,
    pair_rng,
    rotation_angle_deg,
)
from weights_tools.data.mix import (
    MATCHING_STYLES,
    SCENARIOS,
    MixConfig,
    sample_n,
    sample_v2_batch,
    scenario_config,
)

THR = 1e-4


def fov_deg(K, size):
    return math.degrees(2.0 * math.atan((size[0] / 2.0) / K[0, 0]))


def projected(p):
    """Noise-free image-2 projection of the construction inliers' scene points."""
    X = p.points3d[p.is_inlier]
    X2 = X @ p.R.T + p.baseline * p.t
    q = X2 @ p.K2.T
    return q[:, :2] / q[:, 2:3]


# ----------------------------------------------------------------------------- cameras


def test_log_focal_fov_reaches_both_ends_and_favours_narrow_views():
    rng = np.random.default_rng(0)
    fovs = np.degrees([syn.sample_fov(rng, (12.0, 100.0), "log_focal") for _ in range(4000)])
    assert fovs.min() >= 12.0 and fovs.max() <= 100.0
    assert fovs.min() < 13.0 and fovs.max() > 97.0
    # uniform FOV would put 15 % below 25 deg; log-uniform focal puts about 30 % there
    assert 0.25 < np.mean(fovs < 25.0) < 0.38


def test_uniform_fov_draws_the_same_numbers_as_before():
    """Default configs keep their random stream (the v1 suites stay the same pairs)."""
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(5):
        assert syn.sample_fov(a, (40.0, 100.0), "uniform") == math.radians(b.uniform(40, 100))


def test_v2_cameras_cover_fov_sizes_and_principal_offsets():
    cfg = scenario_config("outdoor", "nn", 300)
    rng = np.random.default_rng(1)
    cams = [syn._sample_camera(rng, cfg) for _ in range(600)]
    fovs = np.array([fov_deg(K, s) for K, s in cams])
    longs = np.array([max(s) for _, s in cams])
    off = np.array([abs(K[0, 2] - (s[0] - 1) / 2.0) / s[0] for K, s in cams])
    assert fovs.min() < 14.0 and fovs.max() > 90.0
    assert longs.min() == 480 and longs.max() == 2000
    assert off.max() > 0.10 and off.max() <= 0.12 + 1e-12
    assert any(s[1] > s[0] for _, s in cams)  # portrait images too


# ----------------------------------------------------------------------------- new cases


@pytest.mark.parametrize("name", list(SCENARIOS))
@pytest.mark.parametrize("style", list(MATCHING_STYLES))
def test_every_scenario_has_exact_labels(name, style):
    cfg = scenario_config(name, style, 400).replace(noise_px=0.0)
    p = generate_pair(pair_rng(11, 0), cfg)
    assert p.n == 400
    inl = p.is_inlier
    # inliers: their scene point projects exactly onto kp2 and they lie on the epipolar lines
    np.testing.assert_allclose(projected(p), p.kp2[inl], atol=1e-6)
    assert p.ys[inl].max() < 1e-12
    # outliers: gross ones are off the epipolar lines
    uni = p.outlier_kind == UNIFORM
    if uni.sum() >= 10:
        assert np.mean(p.ys[uni] > THR) > 0.7
    lo, hi = MATCHING_STYLES[style]["inlier_ratio_range"]
    assert lo - 0.01 <= p.inlier_ratio <= hi + 0.01


def test_ratio_style_is_the_high_inlier_regime():
    def ratios(style):
        return [generate_pair(pair_rng(5, i), scenario_config("outdoor", style, 300)).inlier_ratio
                for i in range(12)]
    nn, rt = ratios("nn"), ratios("ratio")
    assert max(nn) <= 0.31 and min(rt) >= 0.29
    assert max(rt) > 0.8


def test_inplane_rotation_reaches_large_angles_and_keeps_labels_exact():
    cfg = scenario_config("rotated", "nn", 300).replace(noise_px=0.0, max_rotation_deg=5.0)
    angles = []
    for i in range(12):
        p = generate_pair(pair_rng(21, i), cfg)
        np.testing.assert_allclose(projected(p), p.kp2[p.is_inlier], atol=1e-6)
        angles.append(rotation_angle_deg(p.R))
    assert max(angles) > 90.0  # impossible with max_rotation_deg 5 alone


def test_inplane_rotation_off_consumes_no_random_numbers():
    base = SyntheticConfig(n_points=200)
    a = generate_pair(pair_rng(1, 0), base)
    b = generate_pair(pair_rng(1, 0), base.replace(inplane_rotation_deg=0.0))
    np.testing.assert_array_equal(a.xs, b.xs)


def test_orbit_motion_turns_about_the_object_with_an_empty_background():
    cfg = scenario_config("object", "nn", 300).replace(
        noise_px=0.0, orbit_deg_range=(30.0, 30.0), inplane_rotation_deg=0.0)
    for i in range(4):
        p = generate_pair(pair_rng(31, i), cfg)
        assert p.scene == "object" and p.motion == "orbit"
        # turntable: the rotation is the orbit angle (plus <= 3 deg of aim jitter)
        assert 26.9 <= rotation_angle_deg(p.R) <= 33.1
        # all points with a scene point are on the object: within a few radii of its centre
        X = p.points3d[np.isfinite(p.points3d[:, 0])]
        c = np.median(X, axis=0)
        r = np.linalg.norm(X - c, axis=1)
        assert r.max() < 0.6 * np.linalg.norm(c)  # nothing in the background
        # camera 2 is as far from the object as camera 1 (same circle)
        C2 = -p.R.T @ (p.baseline * p.t)
        assert abs(np.linalg.norm(C2 - c) - np.linalg.norm(c)) < 0.35 * np.linalg.norm(c)
        np.testing.assert_allclose(projected(p), p.kp2[p.is_inlier], atol=1e-6)


def test_config_rejects_bad_new_values():
    with pytest.raises(ValueError, match="fov_sampling"):
        SyntheticConfig(fov_sampling="gaussian")
    with pytest.raises(ValueError, match="inplane_rotation_deg"):
        SyntheticConfig(inplane_rotation_deg=200.0)
    with pytest.raises(ValueError, match="scenario"):
        scenario_config("space", "nn", 100)
    with pytest.raises(ValueError, match="matching style"):
        scenario_config("outdoor", "mutual", 100)
    with pytest.raises(ValueError, match="unknown key"):
        MixConfig.from_dict({"n_rnage": (1, 2)})
    with pytest.raises(ValueError, match="n_range"):
        MixConfig(n_range=(500, 100))
    with pytest.raises(ValueError, match="scenario_weights"):
        MixConfig(scenario_weights=(1.0,))


# ----------------------------------------------------------------------------- batches


def test_n_per_batch_is_log_uniform_over_256_to_4000():
    rng = np.random.default_rng(0)
    ns = np.array([sample_n(rng, (256, 4000)) for _ in range(3000)])
    assert ns.min() >= 256 and ns.max() <= 4000
    assert ns.min() < 280 and ns.max() > 3700
    assert 0.4 < np.mean(ns < 1000) < 0.6  # log-uniform: ln(1000/256) / ln(4000/256) = 0.49


def test_v2_batches_are_seeded_and_share_n():
    cfg = MixConfig(n_range=(64, 200))
    a = sample_v2_batch(np.random.default_rng(7), 4, cfg)
    b = sample_v2_batch(np.random.default_rng(7), 4, cfg)
    c = sample_v2_batch(np.random.default_rng(8), 4, cfg)
    for k in ("xs", "ys", "E"):
        np.testing.assert_array_equal(a[k], b[k])
    assert a["xs"].shape[0] == 4 and a["xs"].shape[2] == 4 and a["ys"].shape == a["xs"].shape[:2]
    assert 64 <= a["xs"].shape[1] <= 200
    assert a["sources"] == b["sources"] and all(s.startswith("geo:") for s in a["sources"])
    assert not np.array_equal(a["xs"], c["xs"]) or a["xs"].shape != c["xs"].shape
    # E is the true essential matrix of each pair: its own inliers satisfy it
    x = a["xs"].astype(np.float64)
    for i in range(4):
        d = syn.symmetric_epipolar_distance(x[i, :, :2], x[i, :, 2:], a["E"][i])
        lab = a["ys"][i] < THR
        assert lab.any() and np.all(d[lab] < 2 * THR)


class _FakePool:
    """A stand-in PoolReader of two rendered-looking pairs (ratios known)."""

    def __init__(self):
        rng = np.random.default_rng(0)
        self.size = 2
        self.recs = []
        for m in (50, 500):
            ratios = np.linspace(0.5, 1.0, m)
            self.recs.append({"xs": rng.normal(size=(m, 4)), "ys": ratios.copy(),
                              "ratios": ratios, "mutuals": np.ones(m, bool),
                              "R": np.eye(3), "t": np.array([1.0, 0, 0]), "scene": "room",
                              "f": 500.0})

    def get(self, k):
        return self.recs[k]


def test_rendered_slots_use_the_pool_and_the_ratio_style_keeps_low_ratios():
    pool = _FakePool()
    cfg = MixConfig(rendered_share=1.0, ratio_style_prob=1.0, ratio_test_range=(0.6, 0.6))
    rng = np.random.default_rng(0)
    seen_short = False
    for _ in range(8):
        b = sample_v2_batch(rng, 2, cfg, pool=pool, n=100)
        assert b["n_rendered"] == 2 and b["xs"].shape == (2, 100, 4)
        for i, src in enumerate(b["sources"]):
            assert src == "rendered:room:ratio"
            # ys holds the ratio here: the 100 lowest ratios of the 500-match pair, or all
            # 50 matches (repeated) of the short one
            assert b["ys"][i].max() <= 0.6 + 1e-6 or np.unique(b["ys"][i]).size <= 100
        seen_short |= b["n_repeated"] > 0
    assert seen_short


def test_empty_pool_means_geometric_pairs_only():
    pool = _FakePool()
    pool.size = 0
    b = sample_v2_batch(np.random.default_rng(0), 3, MixConfig(rendered_share=1.0,
                                                                n_range=(64, 64)), pool=pool)
    assert b["n_rendered"] == 0 and b["xs"].shape == (3, 64, 4)


def test_v1_replay_share_draws_v1_pairs_and_zero_changes_nothing():
    pool = _FakePool()
    # share 0 (the default) consumes no random numbers: batches equal those of older runs
    base = sample_v2_batch(np.random.default_rng(3), 4, MixConfig(n_range=(64, 64)), pool=pool)
    zero = sample_v2_batch(np.random.default_rng(3), 4, MixConfig(n_range=(64, 64), v1_share=0.0),
                           pool=pool)
    np.testing.assert_array_equal(base["xs"], zero["xs"])
    assert base["sources"] == zero["sources"]
    # share 1: every slot is a v1-generator pair (even with a pool), same as SyntheticConfig()'s
    rng = np.random.default_rng(4)
    b = sample_v2_batch(rng, 3, MixConfig(n_range=(80, 80), v1_share=1.0), pool=pool)
    assert b["sources"] == ["geo:v1:nn"] * 3 and b["n_rendered"] == 0
    rng = np.random.default_rng(4)
    sample_n(rng, (80, 80))
    rng.random()
    ref = syn.generate_pair(rng, syn.SyntheticConfig(n_points=80))
    np.testing.assert_array_equal(b["xs"][0], ref.xs.astype(np.float32))
    x = b["xs"].astype(np.float64)
    for i in range(3):
        d = syn.symmetric_epipolar_distance(x[i, :, :2], x[i, :, 2:], b["E"][i])
        lab = b["ys"][i] < THR
        assert lab.any() and np.all(d[lab] < 2 * THR)
    # a share in between mixes the kinds
    srcs = sum((sample_v2_batch(rng, 8, MixConfig(n_range=(64, 64), v1_share=0.5),
                                pool=pool)["sources"] for _ in range(6)), [])
    k = sum(s == "geo:v1:nn" for s in srcs)
    assert 12 <= k <= 36 and any(s.startswith("rendered") for s in srcs)
    with pytest.raises(ValueError, match="v1_share"):
        MixConfig(v1_share=1.5)
