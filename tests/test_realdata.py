"""Real image scenes: the shipped Strecha mini set and the ``images:`` suite loader."""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from bclfilter.realdata import rescale_intrinsics, strecha_mini_dir

# ../shared beside the checkout (as in conftest.py); tests that need it skip without it.
SHARED = Path(os.environ.get("BCLFILTER_SHARED",
                            Path(__file__).resolve().parents[2] / "shared"))

SCENES = ("fountain-P11", "Herz-Jesus-P8", "entry-P10")


def _cams(scene):
    return json.loads((strecha_mini_dir() / scene / "cameras.json").read_text())["cameras"]


# ----------------------------------------------------------------------------- shipped assets


@pytest.mark.parametrize("scene", SCENES)
def test_shipped_scene_images_match_cameras(scene):
    cams = _cams(scene)
    assert len(cams) >= 8
    for name, cam in cams.items():
        img = cv2.imread(str(strecha_mini_dir() / scene / name), cv2.IMREAD_GRAYSCALE)
        assert img.shape == (cam["height"], cam["width"]) == (427, 640)
        R = np.asarray(cam["R"])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)


def test_rescale_intrinsics_pixel_centre_convention():
    # A bright square covering old pixels [100, 140) x [60, 100) has its centroid at 119.5,
    # 79.5 (pixel centres at integers); after an INTER_AREA resize the centroid must land
    # where the rescaled K says: u' = s (u + 0.5) - 0.5.
    img = np.zeros((683, 1024), np.float32)
    img[60:100, 100:140] = 1.0
    small = cv2.resize(img, (640, 427), interpolation=cv2.INTER_AREA)
    ys, xs = np.mgrid[0:427, 0:640]
    cu, cv_ = (small * xs).sum() / small.sum(), (small * ys).sum() / small.sum()
    K = rescale_intrinsics(np.array([[1.0, 0, 119.5], [0, 1.0, 79.5], [0, 0, 1]]),
                           640 / 1024, 427 / 683)
    assert abs(K[0, 2] - cu) < 0.02 and abs(K[1, 2] - cv_) < 0.02
    assert K[0, 0] == pytest.approx(0.625) and K[1, 1] == pytest.approx(427 / 683)


def test_rescale_intrinsics_rejects_bad_shape():
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        rescale_intrinsics(np.eye(2), 0.5, 0.5)


def _sampson_px(F, p1, p2):
    x1 = np.c_[p1, np.ones(len(p1))]
    x2 = np.c_[p2, np.ones(len(p2))]
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    num = np.sum(x2 * Fx1, axis=1) ** 2
    return np.sqrt(num / (Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2))


def _gt_fundamental(cam1, cam2):
    R1, R2 = np.asarray(cam1["R"]), np.asarray(cam2["R"])
    t1, t2 = np.asarray(cam1["t"]), np.asarray(cam2["t"])
    R = R2 @ R1.T
    t = t2 - R @ t1
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    K1, K2 = np.asarray(cam1["K"]), np.asarray(cam2["K"])
    return np.linalg.inv(K2).T @ (tx @ R) @ np.linalg.inv(K1)


def test_shipped_cameras_explain_sift_matches():
    # Ratio-tested SIFT matches on a shipped pair: most lie on the ground-truth epipolar lines
    # within a pixel; a K whose principal point is off by 6 px explains them clearly worse.
    scene, a, b = "fountain-P11", "0003.jpg", "0004.jpg"
    cams = _cams(scene)
    sift = cv2.SIFT_create(1000)
    kps, descs = [], []
    for name in (a, b):
        img = cv2.imread(str(strecha_mini_dir() / scene / name), cv2.IMREAD_GRAYSCALE)
        kp, d = sift.detectAndCompute(img, None)
        kps.append(np.float64([k.pt for k in kp]))
        descs.append(d)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(descs[0], descs[1], k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.7 * m[1].distance]
    p1 = kps[0][[m.queryIdx for m in good]]
    p2 = kps[1][[m.trainIdx for m in good]]
    assert len(good) > 150
    d = _sampson_px(_gt_fundamental(cams[a], cams[b]), p1, p2)
    assert np.median(d) < 0.2  # measured 0.064 px
    assert np.mean(d < 1.0) > 0.8
    shifted = {k: dict(v) for k, v in cams.items()}
    for k in (a, b):
        K = np.array(shifted[k]["K"])
        K[1, 2] += 6.0
        shifted[k]["K"] = K.tolist()
    d_bad = _sampson_px(_gt_fundamental(shifted[a], shifted[b]), p1, p2)
    assert np.median(d_bad) > 2 * np.median(d)


@pytest.mark.parametrize("scene", SCENES)
def test_shipped_cameras_are_the_shared_ones_rescaled(scene):
    src = SHARED / "data" / "strecha" / scene / "cameras.json"
    if not src.is_file():
        pytest.skip(f"{src} not found")
    big = json.loads(src.read_text())["cameras"]
    small = _cams(scene)
    assert sorted(big) == sorted(small)
    for name, cam in small.items():
        ref = big[name]
        K = rescale_intrinsics(ref["K"], cam["width"] / ref["width"],
                               cam["height"] / ref["height"])
        np.testing.assert_allclose(cam["K"], K, rtol=0, atol=1e-9)
        assert cam["R"] == ref["R"] and cam["t"] == ref["t"]
