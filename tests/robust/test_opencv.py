"""bclfilter.robust.opencv: OpenCV's estimators run in the pixel frame (thresholds in pixels,
as OpenCV tunes them) and report in the normalised one."""

import cv2
import numpy as np
import pytest

import bclfilter
from bclfilter.geometry import rotation_error_deg
from bclfilter.pipeline import estimate_normalized, verify
from bclfilter.robust import OpenCVBackend, get_backend
from tests.helpers import normalized_pair, oracle_net

pytestmark = pytest.mark.usefixtures("one_thread")


def test_pixel_frame_backend_is_the_same_geometry():
    p, x1, x2, th, f = normalized_pair(16, n=300)
    for method in ("RANSAC", "USAC_MAGSAC"):
        est = OpenCVBackend(method, focal=f).estimate(x1, x2, th, max_iters=2000)
        assert est.ok
        inl = verify(est.E, x1, x2, th)  # E is in the normalised frame
        assert inl[p.is_inlier].mean() > 0.8 and p.is_inlier[inl].mean() > 0.9
    # RANSAC is scale-invariant: the same answer as OpenCV on the normalised points
    a = OpenCVBackend("RANSAC", focal=f).estimate(x1, x2, th)
    b = get_backend("RANSAC").estimate(x1, x2, th)
    assert (a.inliers == b.inliers).mean() > 0.99


def test_pixel_frame_prosac_maps_the_mask_back():
    p, x1, x2, th, f = normalized_pair(17, n=300)
    order = np.argsort(~p.is_inlier, kind="stable")  # true inliers first
    est = OpenCVBackend("USAC_PROSAC", focal=f).estimate(x1, x2, th, order=order)
    assert est.ok
    assert (est.inliers == verify(est.E, x1, x2, th)).mean() > 0.98
    assert est.inliers[p.is_inlier].mean() > 0.8


def test_pixel_frame_backend_failure_is_reported():
    est = OpenCVBackend("USAC_MAGSAC", focal=500.0).estimate(np.zeros((3, 2)), np.zeros((3, 2)),
                                                             1e-3)
    assert not est.ok and "at least 5" in est.error and est.E is None


def test_usac_parallel_by_name_and_flag():
    p, x1, x2, th, f = normalized_pair(8, n=400, inlier_ratio=0.3, threshold_px=1.0)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # OpenCV's parallel USAC is reproducible only on one thread (measured:
    try:                  # on two, 4 runs in 12 ended at 13.5 deg instead of 0.7)
        r = estimate_normalized(oracle_net(p), x1, x2, th, refine="USAC_PARALLEL", focal=f)
    finally:
        cv2.setNumThreads(threads)
    assert r.backend == "BCLNET+USAC_PARALLEL" and float(rotation_error_deg(r.R, p.R)) < 2.0
    E, mask = bclfilter.find_essential_bcl(p.kp1, p.kp2, p.K1, cv2.USAC_PARALLEL,
                                           cameraMatrix2=p.K2, model=oracle_net(p))
    assert E.shape == (3, 3) and mask.shape == (len(p.kp1), 1)
