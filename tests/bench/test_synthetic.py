"""Tests of the synthetic two-view correspondence generator (bclfilter.bench.synthetic)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bclfilter.bench import synthetic as syn
from bclfilter.bench.synthetic import (
    INLIER,
    LOCAL_CONSISTENT,
    NEAR_MISS,
    UNIFORM,
    GeneratedPair,
    SyntheticConfig,
    SyntheticGenerationError,
    generate_pair,
    generate_pairs,
    rotation_angle_deg,
    sample_batch,
)
from tests.helpers import homogeneous, project, skew

THR = 1e-4
ARRAY_FIELDS = ("kp1", "kp2", "K1", "K2", "R", "t", "E", "xs", "ys", "is_inlier",
                "outlier_kind", "patch_id", "points3d", "patch_H")


# ----------------------------------------------------------------------------- helpers


def to_cam2(p: GeneratedPair, X):
    return X @ p.R.T + p.baseline * p.t


def ys_reference(x1, x2, E):
    """Direct transcription of the labelling formula, one point at a time."""
    out = []
    for a, b in zip(homogeneous(x1), homogeneous(x2)):
        ea, eb = E @ a, E.T @ b
        out.append((b @ E @ a) ** 2 * (1.0 / (ea[0] ** 2 + ea[1] ** 2 + 1e-15)
                                       + 1.0 / (eb[0] ** 2 + eb[1] ** 2 + 1e-15)))
    return np.array(out)


def fit_homography(p1, p2):
    """Plain normalized DLT (independent of the generator's own transform)."""
    def norm_T(p):
        c = p.mean(0)
        s = math.sqrt(2.0) / np.mean(np.linalg.norm(p - c, axis=1))
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    T1, T2 = norm_T(p1), norm_T(p2)
    q1 = homogeneous(p1) @ T1.T
    q2 = homogeneous(p2) @ T2.T
    rows = []
    for (x, y, w), (u, v, z) in zip(q1, q2):
        rows.append([0, 0, 0, -z * x, -z * y, -z * w, v * x, v * y, v * w])
        rows.append([z * x, z * y, z * w, 0, 0, 0, -u * x, -u * y, -u * w])
    H = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    H = np.linalg.inv(T2) @ H @ T1
    return H / H[2, 2]


def apply_h(H, p):
    q = homogeneous(p) @ H.T
    return q[:, :2] / q[:, 2:3]


def inside(kp, size):
    w, h = size
    return bool(kp.min() >= 0 and kp[:, 0].max() <= w - 1 and kp[:, 1].max() <= h - 1)


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def default_pairs():
    return generate_pairs(2024, 24, SyntheticConfig(scene="mixed"))


@pytest.fixture(scope="module")
def clean_pairs():
    return generate_pairs(7, 10, SyntheticConfig(noise_px=0.0, scene="mixed"))


# ----------------------------------------------------------------------------- geometry


def test_zero_noise_inliers_exact(clean_pairs):
    for p in clean_pairs:
        inl = p.is_inlier
        assert inl.any()
        assert p.ys[inl].max() < 1e-12
        X = p.points3d[inl]
        # kp1 is exactly the projection of the scene point, kp2 its reprojection in camera 2
        np.testing.assert_allclose(project(p.K1, X), p.kp1[inl], atol=1e-8)
        X2 = to_cam2(p, X)
        assert np.all(X2[:, 2] > 0)
        np.testing.assert_allclose(project(p.K2, X2), p.kp2[inl], atol=1e-8)
        # algebraic epipolar constraint on the normalized points
        alg = np.einsum("ni,ij,nj->n", homogeneous(p.xs[inl, 2:]), p.E, homogeneous(p.xs[inl, :2]))
        assert np.abs(alg).max() < 1e-12


def test_noisy_inliers_reproject_noiseless(default_pairs):
    pooled = []
    for p in default_pairs:
        inl = p.is_inlier
        X = p.points3d[inl]
        # noiseless reprojections satisfy x2^T E x1 = 0 exactly
        x1 = np.linalg.solve(p.K1, homogeneous(project(p.K1, X)).T).T
        x2 = np.linalg.solve(p.K2, homogeneous(project(p.K2, to_cam2(p, X))).T).T
        assert np.abs(np.einsum("ni,ij,nj->n", x2, p.E, x1)).max() < 1e-12
        # the noisy keypoints are within a few sigma of them
        d1 = np.linalg.norm(p.kp1[inl] - project(p.K1, X), axis=1)
        assert d1.max() < 6.0 * p.noise_px + 1e-9
        med = float(np.median(p.ys[inl]))
        assert med < THR, (med, p.noise_px)
        pooled.append(p.ys[inl])
    assert np.median(np.concatenate(pooled)) < 1e-5


def test_small_noise_far_below_threshold():
    for p in generate_pairs(3, 6, SyntheticConfig(noise_px=0.5, scene="mixed")):
        assert np.median(p.ys[p.is_inlier]) < 2e-5


def test_outliers_violate_epipolar_geometry(default_pairs):
    ys = np.concatenate([p.ys for p in default_pairs])
    kind = np.concatenate([p.outlier_kind for p in default_pairs])
    expectations = {UNIFORM: (0.9, 1e-2), NEAR_MISS: (0.7, 3e-4), LOCAL_CONSISTENT: (0.85, 3e-3)}
    for k, (min_frac, min_median) in expectations.items():
        sel = ys[kind == k]
        assert len(sel) > 100
        assert np.mean(sel > THR) > min_frac, (k, np.mean(sel > THR))
        assert np.median(sel) > min_median, (k, np.median(sel))


def test_ys_matches_reference_formula(default_pairs):
    p = default_pairs[0]
    idx = np.arange(0, p.n, 37)
    ref = ys_reference(p.xs[idx, :2], p.xs[idx, 2:], p.E)
    np.testing.assert_allclose(p.ys[idx], ref, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(
        syn.symmetric_epipolar_distance(p.xs[idx, :2], p.xs[idx, 2:], p.E), ref, rtol=1e-9)


def test_xs_are_normalized_keypoints(default_pairs):
    for p in default_pairs[:5]:
        np.testing.assert_allclose(p.xs[:, :2], (homogeneous(p.kp1) @ np.linalg.inv(p.K1).T)[:, :2],
                                   atol=1e-12)
        np.testing.assert_allclose(p.xs[:, 2:], (homogeneous(p.kp2) @ np.linalg.inv(p.K2).T)[:, :2],
                                   atol=1e-12)


def test_near_miss_displacement_range():
    cfg = SyntheticConfig(noise_px=0.0, outlier_mix=(0.0, 1.0, 0.0), inlier_ratio=0.3,
                          n_points=800, scene="mixed")
    for p in generate_pairs(11, 6, cfg):
        nm = p.outlier_kind == NEAR_MISS
        assert nm.sum() == 800 - 240
        true_kp2 = project(p.K2, to_cam2(p, p.points3d[nm]))
        d = np.linalg.norm(p.kp2[nm] - true_kp2, axis=1)
        assert d.min() >= 5.0 - 1e-9 and d.max() <= 50.0 + 1e-9
        # kp1 is the exact true keypoint
        np.testing.assert_allclose(p.kp1[nm], project(p.K1, p.points3d[nm]), atol=1e-8)
        # displacement directions are spread out (not all along one axis)
        ang = np.arctan2(*(p.kp2[nm] - true_kp2).T)
        assert np.std(np.cos(ang)) > 0.5


def test_local_consistent_patches():
    cfg = SyntheticConfig(noise_px=0.0, outlier_mix=(0.0, 0.0, 1.0), inlier_ratio=0.4,
                          n_points=1000, scene="mixed")
    lo, hi = cfg.patch_size_range
    for p in generate_pairs(5, 5, cfg):
        loc = p.outlier_kind == LOCAL_CONSISTENT
        assert loc.sum() == 600
        assert np.all(p.patch_id[~loc] == -1)
        assert np.all(np.isnan(p.points3d[loc]))
        ids = np.unique(p.patch_id[loc])
        assert len(ids) == len(p.patch_H) >= 600 // (hi + lo)
        spread_all = np.linalg.norm(p.kp1 - p.kp1.mean(0), axis=1).mean()
        shifts = []
        for i in ids:
            m = p.patch_id == i
            a, b = p.kp1[m], p.kp2[m]
            assert lo <= m.sum() <= hi + lo
            # one transform maps the whole patch: the stored one, and an independent DLT fit
            np.testing.assert_allclose(apply_h(p.patch_H[i], a), b, atol=1e-6)
            H = fit_homography(a, b)
            assert np.abs(apply_h(H, a) - b).max() < 1e-5
            # spatially clustered in image 1
            radius = np.linalg.norm(a - a.mean(0), axis=1).mean()
            assert radius < 1.5 * cfg.patch_sigma_px[1]
            assert radius < 0.5 * spread_all
            # ... but not the true geometry: agree with each other, violate E
            assert np.median(p.ys[m]) > THR
            shifts.append(b.mean(0) - a.mean(0))
        # different patches use different transforms
        if len(shifts) > 1:
            assert np.ptp(np.array(shifts), axis=0).max() > 1.0


# ----------------------------------------------------------------------------- counts


@pytest.mark.parametrize("n", [100, 777, 2000])
@pytest.mark.parametrize("ratio", [0.0, 0.02, 0.37, 0.8, 1.0])
def test_requested_count_and_ratio(n, ratio):
    cfg = SyntheticConfig(n_points=n, inlier_ratio=ratio)
    p = generate_pair(np.random.default_rng(n + int(ratio * 100)), cfg)
    n_in = math.floor(ratio * n + 0.5)
    assert p.n == n and p.kp1.shape == (n, 2) and p.xs.shape == (n, 4) and p.ys.shape == (n,)
    assert int(p.is_inlier.sum()) == n_in
    assert p.inlier_ratio == pytest.approx(n_in / n)
    assert abs(p.inlier_ratio - ratio) <= 0.5 / n + 1e-12
    counts = np.bincount(p.outlier_kind, minlength=4)
    assert counts[INLIER] == n_in and counts.sum() == n
    w = np.array(cfg.outlier_mix) / sum(cfg.outlier_mix)
    assert np.all(np.abs(counts[1:] - (n - n_in) * w) < 1.0)
    assert np.array_equal(p.is_inlier, p.outlier_kind == INLIER)


@settings(max_examples=15, deadline=None)
@given(n=st.integers(20, 600), ratio=st.floats(0.0, 1.0),
       mix=st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 3)).filter(
           lambda m: sum(m) > 0), seed=st.integers(0, 2**31))
def test_counts_property(n, ratio, mix, seed):
    p = generate_pair(np.random.default_rng(seed),
                      SyntheticConfig(n_points=n, inlier_ratio=ratio, outlier_mix=mix))
    n_in = math.floor(ratio * n + 0.5)
    counts = np.bincount(p.outlier_kind, minlength=4)
    assert p.n == n and counts[0] == n_in
    for k in range(3):
        if mix[k] == 0:
            assert counts[k + 1] == 0


def test_inlier_ratio_range_honoured(default_pairs):
    lo, hi = SyntheticConfig().inlier_ratio_range
    ratios = np.array([p.inlier_ratio for p in default_pairs])
    assert np.all(ratios >= lo - 1e-3) and np.all(ratios <= hi + 1e-3)
    assert ratios.std() > 0.05  # really drawn per pair


def test_correspondences_are_shuffled():
    p = generate_pair(np.random.default_rng(0), SyntheticConfig(inlier_ratio=0.5))
    pos = np.flatnonzero(p.is_inlier)
    assert abs(pos.mean() / p.n - 0.5) < 0.05
    assert 0.4 < p.is_inlier[: p.n // 2].mean() < 0.6
    for k in (UNIFORM, NEAR_MISS, LOCAL_CONSISTENT):
        assert abs(np.flatnonzero(p.outlier_kind == k).mean() / p.n - 0.5) < 0.1


# ----------------------------------------------------------------------------- determinism


def _same(a: GeneratedPair, b: GeneratedPair) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
               for f in ARRAY_FIELDS if getattr(a, f).dtype.kind == "f") and all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ARRAY_FIELDS if getattr(a, f).dtype.kind != "f")


def test_determinism_per_seed():
    cfg = SyntheticConfig(n_points=500, scene="mixed")
    a = generate_pairs(123, 4, cfg)
    b = generate_pairs(123, 4, cfg)
    assert all(_same(x, y) for x, y in zip(a, b))
    # pair i depends only on (seed, i)
    c = generate_pairs(123, 2, cfg, start=2)
    assert _same(a[2], c[0]) and _same(a[3], c[1])
    assert _same(generate_pairs(123, 1, cfg)[0], a[0])
    # different seeds / indices differ
    d = generate_pairs(124, 4, cfg)
    assert not any(np.array_equal(x.kp1, y.kp1) for x, y in zip(a, d))
    assert not np.array_equal(a[0].kp1, a[1].kp1)
    # generate_pair is a pure function of the generator state
    e1 = generate_pair(np.random.default_rng(9), cfg)
    e2 = generate_pair(np.random.default_rng(9), cfg)
    assert _same(e1, e2)


# ----------------------------------------------------------------------------- cameras, motion


def test_intrinsics_and_motion_ranges(default_pairs):
    cfg = SyntheticConfig()
    allowed = set(cfg.image_sizes) | {(h, w) for w, h in cfg.image_sizes}
    for p in default_pairs:
        for K, size in ((p.K1, p.size1), (p.K2, p.size2)):
            assert tuple(size) in allowed
            w, h = size
            fov = math.degrees(2.0 * math.atan(w / (2.0 * K[0, 0])))
            assert 40.0 - 1e-9 <= fov <= 100.0 + 1e-9
            assert 0.95 - 1e-12 <= K[1, 1] / K[0, 0] <= 1.05 + 1e-12
            assert abs(K[0, 2] - (w - 1) / 2) <= 0.05 * w + 1e-9
            assert abs(K[1, 2] - (h - 1) / 2) <= 0.05 * h + 1e-9
            assert K[0, 1] == 0 and np.array_equal(K[2], [0, 0, 1])
        np.testing.assert_allclose(p.R @ p.R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(p.R) == pytest.approx(1.0)
        assert rotation_angle_deg(p.R) <= 30.0 + 1e-9
        assert np.linalg.norm(p.t) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(p.E, skew(p.t) @ p.R, atol=1e-15)
        sv = np.linalg.svd(p.E, compute_uv=False)
        np.testing.assert_allclose(sv, [1.0, 1.0, 0.0], atol=1e-12)
        assert 0.02 - 1e-9 <= p.baseline_ratio <= 0.5 + 1e-9
        assert p.scene in ("outdoor", "indoor")
        assert p.motion in ("forward", "sideways", "mixed")
        assert 0.3 <= p.noise_px <= 2.0
    angles = [rotation_angle_deg(p.R) for p in default_pairs]
    assert max(angles) > 10.0  # not degenerate


def test_scene_depths_and_presets():
    for scene, (dmin, dmax) in (("outdoor", (2.0, 50.0)), ("indoor", (1.5, 25.0))):
        pairs = generate_pairs(1, 6, SyntheticConfig(scene=scene, n_points=600))
        for p in pairs:
            assert p.scene == scene
            z = p.points3d[~np.isnan(p.points3d[:, 0]), 2]
            assert z.min() >= dmin - 1e-9 and z.max() <= dmax + 1e-9
            if scene == "indoor":  # video: one camera
                assert np.array_equal(p.K1, p.K2) and p.size1 == p.size2
    ind = SyntheticConfig.preset("indoor", n_points=100)
    assert ind.scene == "indoor" and ind.same_camera_prob == 1.0 and ind.n_points == 100


def test_points_inside_both_images(default_pairs):
    for p in default_pairs:
        assert inside(p.kp1, p.size1) and inside(p.kp2, p.size2)
    for p in generate_pairs(8, 4, SyntheticConfig(noise_px=2.0)):
        assert inside(p.kp1, p.size1) and inside(p.kp2, p.size2)


def test_keypoints_are_clustered(default_pairs):
    """kp1 is denser in places than a uniform layout (texture-like clustering)."""
    ratios = []
    for p in default_pairs[:8]:
        w, h = p.size1
        hist, _, _ = np.histogram2d(p.kp1[:, 0], p.kp1[:, 1], bins=8, range=[[0, w], [0, h]])
        ratios.append(hist.std() / hist.mean())
    # uniform points give a coefficient of variation of about sqrt(64 / 2000) = 0.18
    assert np.median(ratios) > 0.4


# ----------------------------------------------------------------------------- config


def test_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match="n_pionts"):
        SyntheticConfig(n_pionts=10)
    with pytest.raises(ValueError, match=r"bar.*baz|baz.*bar"):
        SyntheticConfig.from_dict({"n_points": 5, "bar": 1, "baz": 2})
    with pytest.raises(ValueError, match="bogus"):
        SyntheticConfig().replace(bogus=1)
    with pytest.raises(ValueError, match="nope"):
        SyntheticConfig.preset("outdoor", nope=3)
    with pytest.raises(ValueError):
        SyntheticConfig.preset("underwater")


def test_config_validation_and_roundtrip():
    for bad in ({"inlier_ratio": 1.5}, {"n_points": 0}, {"scene": "space"},
                {"noise_px_range": (2.0, 0.3)}, {"outlier_mix": (0, 0, 0)},
                {"fov_deg_range": (40.0, 200.0)}, {"max_retries": 0}):
        with pytest.raises(ValueError):
            SyntheticConfig.from_dict(bad)
    cfg = SyntheticConfig.from_dict({"n_points": 64, "outlier_mix": [1, 2, 3],
                                     "image_sizes": [[320, 240]]})
    assert cfg.outlier_mix == (1, 2, 3) and cfg.image_sizes == ((320, 240),)
    hash(cfg)
    assert SyntheticConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_points = 3  # type: ignore[misc]
    p = generate_pair(np.random.default_rng(0), {"n_points": 64, "image_sizes": [[320, 240]]})
    assert p.n == 64 and p.size1 in ((320, 240), (240, 320))


def test_generation_failure_raises(monkeypatch):
    monkeypatch.setattr(syn, "_try_pair", lambda *a, **k: None)
    with pytest.raises(SyntheticGenerationError, match="could not generate"):
        generate_pair(np.random.default_rng(0), SyntheticConfig(max_retries=2))


# ----------------------------------------------------------------------------- batch


def test_sample_batch_shapes_and_dtypes():
    b = sample_batch(np.random.default_rng(0), 3, SyntheticConfig(n_points=300))
    expect = {"xs": ((3, 300, 4), np.float32), "ys": ((3, 300), np.float32),
              "R": ((3, 3, 3), np.float32), "t": ((3, 3), np.float32),
              "E": ((3, 3, 3), np.float32), "K1": ((3, 3, 3), np.float32),
              "kp1": ((3, 300, 2), np.float32), "is_inlier": ((3, 300), np.bool_),
              "outlier_kind": ((3, 300), np.int8), "inlier_ratio": ((3,), np.float32),
              "size1": ((3, 2), np.int32)}
    for k, (shape, dtype) in expect.items():
        assert b[k].shape == shape and b[k].dtype == dtype, k
    np.testing.assert_allclose(np.linalg.norm(b["t"], axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(b["is_inlier"], b["outlier_kind"] == 0)


# ----------------------------------------------------------------------------- labels


def test_labels_mostly_agree_with_the_construction(default_pairs):
    """ys < 1e-4 and the construction disagree on noisy inliers and near-misses only, rarely
    (measured: 6 % overall, 5 % of inliers, 1 % of uniform outliers)."""
    ys = np.concatenate([p.ys for p in default_pairs])
    kind = np.concatenate([p.outlier_kind for p in default_pairs])
    lab = ys < THR
    overall = float(np.mean(lab != (kind == INLIER)))
    per = {name: float(np.mean(lab[kind == k] != (k == INLIER)))
           for k, name in syn.OUTLIER_KIND_NAMES.items()}
    assert overall < 0.15
    assert per["inlier"] < 0.15 and per["uniform"] < 0.05
