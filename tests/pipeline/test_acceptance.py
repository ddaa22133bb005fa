"""bclfilter.pipeline.acceptance: the final mask is OpenCV's threshold rule, E is always
essential, and degenerate data (no parallax, identical or collinear points) is flagged."""

import warnings

import cv2
import numpy as np
import pytest

import bclfilter
from bclfilter.api import checks
from bclfilter.api.core import BCLFilterWarning
from bclfilter.pipeline import msac_score, verify
from bclfilter.pipeline.acceptance import degeneracy
from tests.helpers import K0, fixed_pose_scene, normalized_pair, pixel_scene, rotation

pytestmark = pytest.mark.usefixtures("one_thread")


def assert_essential(E):
    s = np.linalg.svd(E, compute_uv=False)
    assert s[0] == pytest.approx(s[1], rel=1e-9) and s[2] < 1e-9 * s[0]
    assert np.linalg.norm(E) == pytest.approx(1.0)


# ---------------------------------------------------------------------------------- the mask


def test_verify_is_opencvs_ransac_rule():
    _, x1, x2, th, _ = normalized_pair(2)
    E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), cv2.RANSAC, 0.999, th)
    agree = (verify(E[:3], x1, x2, th) == (mask.ravel() > 0)).mean()
    assert agree >= 0.995  # OpenCV computes the error in float; a borderline point may differ


def test_a_huge_threshold_is_every_point_not_an_overflow():
    """``threshold ** 2`` of 1e300 overflows a Python float; OpenCV takes such a threshold,
    so every point is an inlier and the MSAC score is the plain sum of distances."""
    rng = np.random.default_rng(0)
    x1, x2 = rng.uniform(-1, 1, (20, 2)), rng.uniform(-1, 1, (20, 2))
    E = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 0]])
    assert verify(E, x1, x2, 1e300).all()
    assert np.isfinite(msac_score(E, x1, x2, 1e300))


@pytest.mark.parametrize("refine", ["magsac", "ransac", "lmeds", "prosac", "poselib", None,
                                    "few points"])
def test_returned_E_is_essential_and_explains_the_mask_on_every_path(shipped_model, refine):
    for seed in range(4):
        p1, p2, *_ = fixed_pose_scene(seed=seed, outliers=0.5)
        if refine == "few points":  # below the network minimum: the fallback
            p1, p2 = p1[:20], p2[:20]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BCLFilterWarning)
            E, mask, info = bclfilter.find_essential_bcl(
                p1, p2, K0, model=shipped_model, return_info=True,
                refine="magsac" if refine == "few points" else refine)
        if E is not None:
            assert_essential(E)
            # the mask agrees with the returned E (OpenCV's test, over all points)
            x1 = checks.normalize_pixels(p1, K0, None)
            x2 = checks.normalize_pixels(p2, K0, None)
            np.testing.assert_array_equal(
                mask[:, 0] > 0, verify(E, x1, x2, info["threshold_normalized"]))


# ------------------------------------------------------------------------------ degeneracy


@pytest.mark.parametrize("case", ["identical", "collinear", "same image", "pure rotation"])
def test_degenerate_data_warns_and_says_so_in_info(shipped_model, case):
    p1, p2, *_ = fixed_pose_scene(outliers=0.0, noise=0.0 if case == "same image" else 0.2)
    if case == "identical":
        p1 = np.tile([[320.0, 240.0]], (len(p1), 1))
    elif case == "collinear":
        s = np.linspace(0, 1, len(p1))[:, None]
        p1 = np.c_[50 + 500 * s, 60 + 300 * s]
    elif case == "same image":
        p2 = p1.copy()
    else:
        H = K0 @ rotation([0.3, 1, 0], 4.0) @ np.linalg.inv(K0)
        h = np.c_[p1, np.ones(len(p1))] @ H.T
        p2 = h[:, :2] / h[:, 2:]
    with pytest.warns(BCLFilterWarning, match="degenerate|no essential matrix"):
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=shipped_model,
                                                     return_info=True)
    assert mask.shape == (len(p1), 1) and mask.dtype == np.uint8
    assert E is None or info["degenerate"], info
    if E is not None:
        assert_essential(E)


def test_a_good_scene_is_not_called_degenerate(shipped_model):
    for planar in (False, True):
        p1, p2, *_ = fixed_pose_scene(seed=3, planar=planar)
        with warnings.catch_warnings():
            warnings.simplefilter("error", BCLFilterWarning)
            E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=shipped_model,
                                                         return_info=True)
        assert info["degenerate"] is None and mask.sum() >= 20


def test_same_image_with_half_outliers_is_flagged_by_its_support_off_the_rotation(
        shipped_model):
    """The same image in both views (32 points, half replaced by outliers), RANSAC: 8
    identical points and 3 chance outliers supported E; the rotation explained 8 of 11
    (< 80 %). Fewer than 5 support points off the rotation flag it."""
    p1, p2, *_ = pixel_scene(32, 32, 0.5, "same")
    with pytest.warns(BCLFilterWarning, match="zero parallax"):
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=shipped_model,
                                                     refine="ransac", return_info=True)
    assert E is None or "fewer than 5" in info["degenerate"], info


def test_same_image_is_flagged_when_the_support_shrinks_under_the_projected_E(shipped_model):
    """The same pair with the default estimator: its support (5+ points) shrank to 1 inlier
    under the projected E; the zero-parallax test on all points still flags it."""
    p1, p2, *_ = pixel_scene(32, 32, 0.5, "same")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=shipped_model,
                                                     return_info=True)
    assert any(issubclass(w.category, BCLFilterWarning) for w in caught)
    assert E is None or info["degenerate"]


def test_pure_rotation_with_a_small_support_is_tested_on_all_points(shipped_model):
    """A pure rotation (44 noiseless points, network only): the re-solved E kept 6 inliers,
    too few for the rotation test on the support; the test then runs on all points."""
    p1, p2, *_ = pixel_scene(1, 44, 0.0, "rotation")
    x1n = (p1 - K0[:2, 2]) / K0[0, 0]
    x2n = (p2 - K0[:2, 2]) / K0[0, 0]
    six = np.zeros(44, bool)
    six[:6] = True
    assert "zero parallax" in degeneracy(x1n, x2n, six, 1.0 / K0[0, 0])
    with pytest.warns(BCLFilterWarning, match="degenerate|no essential matrix"):
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=shipped_model,
                                                     refine=None, return_info=True)
    assert E is None or info["degenerate"] or info["fallback"], info
