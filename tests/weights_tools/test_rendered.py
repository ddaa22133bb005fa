"""Tests of the rendered two-view generator (weights_tools.data.rendered)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bclfilter.bench.hdf5 import read_pairs, write_pairs
from bclfilter.bench.synthetic import GeneratedPair, pair_rng
from tests.helpers import skew
from weights_tools.data.rendered import (
    RenderConfig,
    generate_rendered_pairs,
    load_textures,
    match_features,
    render_pair,
)

THR = 1e-4
SMALL = RenderConfig.from_dict({"image_size": (320, 240), "n_features": 500})
ARRAYS = ("kp1", "kp2", "K1", "K2", "R", "t", "E", "xs", "ys", "ratios", "mutuals", "kp2_true",
          "gt_visible")


@pytest.fixture(scope="module", autouse=True)
def _one_cv_thread():
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # results do not depend on it; speed on a busy machine does
    yield
    cv2.setNumThreads(threads)


@pytest.fixture(scope="module")
def small_pairs() -> list[GeneratedPair]:
    return generate_rendered_pairs(7, 3, SMALL)


@pytest.fixture(scope="module")
def full_pair() -> GeneratedPair:
    return generate_rendered_pairs(3, 1)[0]


def sym_epi(K1, K2, E, kp1, kp2):
    """Squared symmetric epipolar distance (normalized), written out independently."""
    h1 = np.linalg.solve(K1, np.column_stack([kp1, np.ones(len(kp1))]).T).T
    h2 = np.linalg.solve(K2, np.column_stack([kp2, np.ones(len(kp2))]).T).T
    l2 = h1 @ E.T  # epipolar lines in image 2 (normalized)
    l1 = h2 @ E
    num = np.sum(h2 * l2, axis=1) ** 2
    return num * (1 / (l2[:, 0] ** 2 + l2[:, 1] ** 2 + 1e-15)
                  + 1 / (l1[:, 0] ** 2 + l1[:, 1] ** 2 + 1e-15))


def line_distance_px(p: GeneratedPair, kp1, kp2):
    """Distance (pixels) of kp2 from the epipolar line of kp1 in image 2."""
    F = np.linalg.inv(p.K2).T @ p.E @ np.linalg.inv(p.K1)
    lines = np.column_stack([kp1, np.ones(len(kp1))]) @ F.T
    return np.abs(np.sum(lines * np.column_stack([kp2, np.ones(len(kp2))]), 1)) / np.hypot(
        lines[:, 0], lines[:, 1])


# ----------------------------------------------------------------------------- ground truth


def test_pose_and_labels_are_consistent(small_pairs):
    for p in small_pairs:
        assert np.allclose(p.R @ p.R.T, np.eye(3), atol=1e-10)
        assert np.linalg.det(p.R) == pytest.approx(1.0)
        assert np.linalg.norm(p.t) == pytest.approx(1.0)
        assert np.allclose(p.E, skew(p.t) @ p.R)
        x1 = np.linalg.solve(p.K1, np.column_stack([p.kp1, np.ones(p.n)]).T).T[:, :2]
        x2 = np.linalg.solve(p.K2, np.column_stack([p.kp2, np.ones(p.n)]).T).T[:, :2]
        assert np.allclose(p.xs, np.column_stack([x1, x2]))
        assert np.allclose(p.ys, sym_epi(p.K1, p.K2, p.E, p.kp1, p.kp2), rtol=1e-6, atol=1e-15)
        assert p.inlier_ratio == pytest.approx(np.mean(p.ys < THR))


def test_true_projections_satisfy_the_epipolar_constraint(small_pairs):
    """The 3-D point seen at each kp1, projected into view 2 with the rendering camera, lies
    on the epipolar line of the stored (R, t, K1, K2): the stored pose is the rendered one."""
    for p in small_pairs:
        vis = p.gt_visible
        assert vis.sum() > 0.3 * p.n
        d = sym_epi(p.K1, p.K2, p.E, p.kp1[vis], p.kp2_true[vis])
        assert np.max(d) < 1e-12
        assert np.max(line_distance_px(p, p.kp1[vis], p.kp2_true[vis])) < 1e-5


def test_matches_at_the_true_projection_are_labelled_inliers(small_pairs):
    """SIFT matches that land within 1 px of where the geometry says are inliers (ys small),
    and there are many of them: the rendered images agree with the stored geometry."""
    for p in small_pairs:
        err = np.linalg.norm(p.kp2 - p.kp2_true, axis=1)
        close = p.gt_visible & (err < 1.0)
        assert close.sum() >= 15, close.sum()
        assert np.all(p.ys[close] < THR)
        assert np.all(line_distance_px(p, p.kp1[close], p.kp2[close]) < 1.0 + 1e-9)
        # most label inliers are real matches, not chance hits on the epipolar line
        lab = p.gt_visible & (p.ys < THR)
        assert np.mean(err[lab] < 3.0) > 0.6


def test_real_matches_are_sub_pixel_accurate(small_pairs):
    """Pooled over pairs, the SIFT matches near the true projection sit well under a pixel from
    it: a rendering off by a 1 % focal length in view 2 already fails this."""
    errs = []
    for p in small_pairs:
        err = np.linalg.norm(p.kp2 - p.kp2_true, axis=1)
        errs.append(err[p.gt_visible & (err < 3.0)])
    errs = np.concatenate(errs)
    assert len(errs) > 100
    assert np.median(errs) < 0.7


def test_outliers_are_far(small_pairs):
    far_ys = []
    for p in small_pairs:
        err = np.linalg.norm(p.kp2 - p.kp2_true, axis=1)
        far = p.gt_visible & (err > 20.0)
        assert far.sum() > 0
        # a wrong match mostly lands far from the epipolar line too (some slide along it)
        assert np.mean(p.ys[far] < THR) < 0.3
        far_ys.append(p.ys[far])
    assert np.median(np.concatenate(far_ys)) > 1e-3
    # and outliers exist: nearest-neighbour matching without a ratio test is not clean
    assert all(p.inlier_ratio < 0.9 for p in small_pairs)


# ----------------------------------------------------------------------------- side information


def test_ratios_and_mutuals(small_pairs, full_pair):
    for p in [*small_pairs, full_pair]:
        assert p.ratios.shape == (p.n,) and p.mutuals.shape == (p.n,)
        assert p.mutuals.dtype == bool
        assert np.all(np.isfinite(p.ratios))
        assert np.all((p.ratios >= 0) & (p.ratios <= 1))
        assert 0.0 < p.mutuals.mean() < 1.0
        # the side information carries signal: mutual / low-ratio matches are inliers more often
        inl = p.ys < THR
        assert inl[p.mutuals].mean() > inl[~p.mutuals].mean()
        assert np.median(p.ratios[inl]) < np.median(p.ratios[~inl])


def test_sift_count_and_full_size_pair(full_pair):
    p = full_pair
    assert p.size1 == p.size2 == (640, 480)
    assert 500 < p.n <= 2000
    assert p.kp1.shape == p.kp2.shape == (p.n, 2) and p.xs.shape == (p.n, 4)
    assert np.all((p.kp1 >= 0) & (p.kp1 <= [639, 479]))
    assert np.all((p.kp2 >= 0) & (p.kp2 <= [639, 479]))
    assert p.images is None


def test_match_features_identity_and_shift():
    tex = cv2.resize(load_textures()[0], (320, 240), interpolation=cv2.INTER_AREA)
    m = match_features(tex, tex, n_features=300)
    assert 0 < len(m["kp1"]) <= 300
    assert np.allclose(m["kp1"], m["kp2"])  # every keypoint finds itself
    assert np.all(m["mutuals"]) and np.all(m["ratios"] < 1e-6)
    shifted = np.roll(tex, (3, 5), axis=(0, 1))  # 5 px right, 3 px down
    m = match_features(tex, shifted, n_features=300)
    d = m["kp2"] - m["kp1"]
    assert np.mean(np.all(np.abs(d - [5, 3]) < 0.05, axis=1)) > 0.7
    with pytest.raises(ValueError, match=r"\(h, w\) uint8"):
        match_features(tex.astype(np.float32), tex)


# ----------------------------------------------------------------------------- determinism, I/O


def test_deterministic_per_seed_and_index(small_pairs):
    again = generate_rendered_pairs(7, 1, SMALL, start=2)[0]  # pair 2 alone
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(again, name), getattr(small_pairs[2], name))
    other = generate_rendered_pairs(8, 1, SMALL)[0]
    assert other.n != small_pairs[0].n or not np.array_equal(other.kp1, small_pairs[0].kp1)
    with_images = render_pair(pair_rng(7, 0), SMALL, return_images=True)
    np.testing.assert_array_equal(with_images.kp2, small_pairs[0].kp2)
    img1, img2 = with_images.images
    assert img1.shape == img2.shape == (240, 320) and img1.dtype == np.uint8
    assert not np.array_equal(img1, img2)


def test_to_record_round_trip(small_pairs, tmp_path):
    pytest.importorskip("h5py")
    path = tmp_path / "rendered.hdf5"
    write_pairs(path, [p.to_record() for p in small_pairs])
    back = read_pairs(path)
    for p, r in zip(small_pairs, back):
        assert np.allclose(r.xs, p.xs, atol=1e-6) and np.allclose(r.ys, p.ys, rtol=1e-5)
        assert np.allclose(r.f1, [p.K1[0, 0], p.K1[1, 1]]) and r.cx2 == pytest.approx(p.K2[0, 2])
        np.testing.assert_array_equal(r.mutuals, p.mutuals.astype(np.float32))


def test_config_validation():
    with pytest.raises(ValueError, match="unknown key"):
        RenderConfig.from_dict({"n_feature": 10})
    with pytest.raises(ValueError, match="image_size"):
        RenderConfig.from_dict({"image_size": (32, 32)})
    with pytest.raises(ValueError, match="baseline_ratio_range"):
        RenderConfig(baseline_ratio_range=(0.5, 0.1))
    with pytest.raises(TypeError):
        render_pair(np.random.default_rng(0), {"n_features": 10})
    assert SMALL.replace(n_features=100).n_features == 100
