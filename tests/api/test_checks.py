"""Checks at the public boundary (bclfilter.api.checks): every bad argument is a ValueError
or TypeError naming what was expected and what came, raised before any computation."""

import warnings

import cv2
import numpy as np
import pytest

import bclfilter
from bclfilter.api import core as api
from bclfilter.api.core import BCLFilterWarning
from tests.helpers import K0, fixed_pose_scene

pytestmark = pytest.mark.usefixtures("one_thread")


# ------------------------------------------------------------- points, cameras, parameters

GOOD = np.random.default_rng(1).uniform(0, 500, (40, 2))
K500 = np.array([[500.0, 0, 250], [0, 500, 250], [0, 0, 1]])


@pytest.mark.parametrize("args,kw,exc,msg", [
    ((np.zeros((0, 2)), np.zeros((0, 2)), K500), {}, ValueError, "at least 5 .* got 0"),
    ((GOOD, GOOD[:30], K500), {}, ValueError, "same number of points, got 40 and 30"),
    ((GOOD[:4], GOOD[:4], K500), {}, ValueError, "at least 5 correspondences, got 4"),
    ((np.where(np.arange(80).reshape(40, 2) == 7, np.nan, GOOD), GOOD, K500), {}, ValueError,
     "1 of 40 points are NaN or inf .first at index 3"),
    ((GOOD, GOOD * np.inf, K500), {}, ValueError, "points2 must be finite"),
    ((GOOD.astype(str), GOOD, K500), {}, TypeError, "real numbers .* got dtype <U"),
    (("points", GOOD, K500), {}, TypeError, "got str"),
    ((GOOD.astype(complex), GOOD, K500), {}, TypeError, "dtype complex128"),
    ((GOOD > 3, GOOD, K500), {}, TypeError, "dtype bool"),
    ((np.zeros((40, 3)), GOOD, K500), {}, ValueError, r"\(N, 2\) or \(N, 1, 2\), got \(40, 3\)"),
    ((GOOD, GOOD, np.zeros((3, 3))), {}, ValueError, "singular"),
    ((GOOD, GOOD, np.eye(3)[:2]), {}, ValueError, r"shape \(3, 3\), got \(2, 3\)"),
    ((GOOD, GOOD, K500 * np.nan), {}, ValueError, "cameraMatrix must be finite"),
    ((GOOD, GOOD, K500), {"threshold": -1.0}, ValueError, "threshold must be positive"),
    ((GOOD, GOOD, K500), {"prob": 1.5}, ValueError, r"prob must be in \(0, 1\)"),
    ((GOOD, GOOD, K500), {"maxIters": 10.5}, ValueError, "whole number"),
    ((GOOD, GOOD, K500, 99), {}, ValueError, "method must be one of the OpenCV flags"),
    ((GOOD, GOOD, K500, "foo"), {}, ValueError, "must name a backend"),
    ((GOOD, GOOD, K500), {"refine": 3.5}, TypeError, "refine must be an OpenCV flag"),
    ((GOOD, GOOD, K500, None, K500, np.zeros(3)), {}, ValueError, "got 3"),
    ((GOOD, GOOD, K500, K500, None, None), {"params": "x"}, TypeError, "cv2.UsacParams, got str"),
    ((GOOD, GOOD, K500, cv2.RANSAC, 0.9, 1.0, 100, None, 1, 2), {}, TypeError,
     "too many positional arguments"),
    ((GOOD, GOOD, K500), {"thresh": 2.0}, TypeError, "unexpected keyword argument 'thresh'"),
    ((GOOD, GOOD), {"focal": 500, "pp": (1, 2, 3)}, ValueError, "pp must be a finite"),
    ((GOOD, GOOD), {"cameraMatrix2": K500}, ValueError, "cameraMatrix2 needs cameraMatrix"),
])
def test_bad_input_raises_naming_expected_and_actual(random_model, args, kw, exc, msg):
    with pytest.raises(exc, match=msg):
        bclfilter.find_essential_bcl(*args, model=random_model, **kw)


def test_ragged_list_is_a_value_error(random_model):
    with pytest.raises(ValueError, match="ragged"):
        bclfilter.find_essential_bcl([[1, 2], [3]] * 5, GOOD[:10], K500, model=random_model)


# ------------------------------------------------------------------ points far out, distortion


@pytest.mark.parametrize("offset", [1e30, 1e20, 1e10])
def test_huge_offset_points_raise_value_error_not_linalg_error(shipped_model, offset):
    p1, p2, *_ = fixed_pose_scene()
    with pytest.raises(ValueError, match="focal lengths from the principal point"):
        bclfilter.find_essential_bcl(p1 + offset, p2 + offset, K0, model=shipped_model)


def test_extreme_distortion_is_value_error_or_well_formed(shipped_model):
    p1, p2, *_ = fixed_pose_scene()
    for d in ([1e30, 0, 0, 0, 0], [-1e12, 1e12, 0, 0, -1e12], [0, 0, 1e8, 1e8, 0]):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", BCLFilterWarning)
                E, mask = bclfilter.find_essential_bcl(p1, p2, K0, np.array(d, float), K0,
                                                       np.array(d, float), model=shipped_model)
        except ValueError as exc:
            assert "normalization" in str(exc)
        else:
            assert mask.shape == (len(p1), 1) and (E is None or np.isfinite(E).all())


# ------------------------------------------------------------------ maxIters, UsacParams, mask


def test_max_iters_beyond_int32_is_value_error(shipped_model):
    p1, p2, *_ = fixed_pose_scene()
    for bad in (2**31, 10**12, 0, -1):
        with pytest.raises(ValueError, match="maxIters"):
            bclfilter.find_essential_bcl(p1, p2, K0, cv2.USAC_MAGSAC, 0.999, 1.0, bad,
                                         model=shipped_model)
        with pytest.raises(ValueError, match="maxIters"):
            bclfilter.filter_matches(p1, p2, np.c_[np.arange(200), np.arange(200)], K0,
                                     maxIters=bad, model=shipped_model)
    E, _ = bclfilter.find_essential_bcl(p1, p2, K0, cv2.USAC_MAGSAC, 0.999, 1.0, 2**31 - 1,
                                        model=shipped_model, refine=None)
    assert E is not None


@pytest.mark.parametrize("field,value", [("sampler", 17), ("score", -1), ("loMethod", 9),
                                         ("neighborsSearch", 5), ("final_polisher", 8),
                                         ("confidence", 1.5), ("threshold", -1.0),
                                         ("maxIterations", 0), ("loIterations", -2)])
def test_invalid_usac_params_are_value_errors(shipped_model, field, value):
    p1, p2, *_ = fixed_pose_scene()
    params = cv2.UsacParams()
    setattr(params, field, value)
    with pytest.raises(ValueError, match=f"params.{field}"):
        bclfilter.find_essential_bcl(p1, p2, K0, K0, np.zeros(5), np.zeros(5), params,
                                     model=shipped_model)


def test_read_only_mask_fails_before_the_computation(shipped_model, monkeypatch):
    p1, p2, *_ = fixed_pose_scene()
    mask = np.zeros((len(p1), 1), np.uint8)
    mask.flags.writeable = False

    def boom(*a, **k):
        raise AssertionError("the computation ran")

    monkeypatch.setattr(api, "estimate_normalized_batch", boom)
    with pytest.raises(ValueError, match="read-only"):
        bclfilter.find_essential_bcl(p1, p2, K0, mask=mask, model=shipped_model)
