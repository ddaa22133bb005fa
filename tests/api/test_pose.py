"""bclfilter.api.pose.estimate_relative_pose: PoseLib-shaped (R, t, info), cheirality on the
final inliers, camera dicts with distortion, unknown options rejected."""

import cv2
import numpy as np
import pytest

import bclfilter
from tests.helpers import generated_pair


@pytest.fixture(scope="module")
def pair():
    return generated_pair(4, n_points=400, inlier_ratio=0.5)


@pytest.fixture(scope="module")
def model(shipped_model):
    return shipped_model


def test_pose_matches_find_essential_and_recover_pose(pair, model):
    R, t, info = bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, pair.K1, pair.K2,
                                                  model=model, max_iters=1000)
    E, mask = bclfilter.find_essential_bcl(pair.kp1, pair.kp2, pair.K1, cameraMatrix2=pair.K2,
                                           model=model)
    np.testing.assert_array_equal(info["inliers"], mask[:, 0] > 0)
    np.testing.assert_allclose(info["E"], E)
    x1 = cv2.undistortPoints(pair.kp1.reshape(-1, 1, 2), pair.K1, None)
    x2 = cv2.undistortPoints(pair.kp2.reshape(-1, 1, 2), pair.K2, None)
    _, R_cv, t_cv, _ = cv2.recoverPose(E, x1, x2, cameraMatrix=np.eye(3), mask=mask.copy())
    np.testing.assert_allclose(R, R_cv, atol=1e-9)
    np.testing.assert_allclose(t, t_cv.reshape(3), atol=1e-9)
    assert info["num_inliers"] == int(mask.sum()) >= info["num_pose_inliers"] > 0
    assert not (info["pose_inliers"] & ~info["inliers"]).any()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert abs(np.linalg.norm(t) - 1) < 1e-9
    assert info["options"]["max_iters"] == 1000 and info["fallback"] is None


def test_camera_dicts_and_poselib_option_names(pair, model):
    K = pair.K1
    cam = {"model": "PINHOLE", "width": 640, "height": 480,
           "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    cam2 = {"model": "PINHOLE", "width": 640, "height": 480,
            "params": [pair.K2[0, 0], pair.K2[1, 1], pair.K2[0, 2], pair.K2[1, 2]]}
    R, t, info = bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, cam, cam2, model=model,
                                                  max_epipolar_error=1.0, max_iterations=1000)
    R0, t0, _ = bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, K, pair.K2, model=model,
                                                 max_iters=1000)
    np.testing.assert_allclose(R, R0)
    # an OPENCV camera with zero distortion is the same camera
    opencv = {"model": "OPENCV", "params": [*cam["params"], 0.0, 0.0, 0.0, 0.0]}
    opencv2 = {"model": "OPENCV", "params": [*cam2["params"], 0.0, 0.0, 0.0, 0.0]}
    R1, _, _ = bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, opencv, opencv2, model=model,
                                                max_iters=1000)
    np.testing.assert_allclose(R1, R0)


def test_unknown_options_and_bad_cameras_raise(pair, model):
    with pytest.raises(TypeError, match="unknown option 'max_iter'"):
        bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, pair.K1, max_iter=5)
    with pytest.raises(ValueError, match="model"):
        bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, {"model": "FISHEYE", "params": []})
    with pytest.raises(ValueError, match="4 params"):
        bclfilter.estimate_relative_pose(pair.kp1, pair.kp2, {"model": "PINHOLE",
                                                              "params": [1, 2, 3]})
    with pytest.raises(ValueError, match="at least 5"):
        bclfilter.estimate_relative_pose(pair.kp1[:4], pair.kp2[:4], pair.K1)
