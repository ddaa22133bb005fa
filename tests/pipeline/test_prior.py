"""bclfilter.pipeline.prior: the AdaLAM keypoint prior from cv2 keypoints and match distances,
and filter_matches using it when the input carries keypoint frames."""

import cv2
import numpy as np
import pytest

import bclfilter
from bclfilter.pipeline.prior import keypoint_prior, match_scores
from tests.helpers import generated_pair, oracle_net

pytestmark = pytest.mark.usefixtures("one_thread")


def test_keypoint_prior_in_filter_matches():
    p = generated_pair(10, n_points=300, inlier_ratio=0.5, noise_px=0.5)
    kp1 = [cv2.KeyPoint(float(x), float(y), 8.0, 30.0) for x, y in p.kp1]
    kp2 = [cv2.KeyPoint(float(x), float(y), 8.0, 30.0) for x, y in p.kp2]
    rng = np.random.default_rng(0)
    d = np.where(p.is_inlier, rng.uniform(50, 150, len(kp1)), rng.uniform(250, 350, len(kp1)))
    knn = [[cv2.DMatch(i, i, float(d[i])), cv2.DMatch(i, (i + 1) % len(kp2), 400.0)]
           for i in range(len(kp1))]
    scores, kind = match_scores(knn)
    assert kind == "ratio" and scores.shape == (300,)
    _, kind = match_scores([m[0] for m in knn])
    assert kind == "pseudo-ratio"
    pairs = np.stack([np.arange(300), np.arange(300)], axis=1)
    mask, how = keypoint_prior(kp1, kp2, knn, pairs)
    assert mask.shape == (300,) and how == "AdaLAM (ratio)"
    assert keypoint_prior(p.kp1, p.kp2, knn, pairs) is None  # coordinates only: no prior
    filt = bclfilter.BCLFilter(model=oracle_net(p))
    kept, info = filt.filter_matches(kp1, kp2, knn, p.K1, p.K2, return_info=True)
    assert info["prior"] == "AdaLAM (ratio)" and info["E"] is not None
    assert np.asarray(info["mask"])[p.is_inlier].mean() > 0.8
    # coordinates-only input keeps working, without a prior
    _, info = filt.filter_matches(p.kp1, p.kp2, pairs, p.K1, p.K2, return_info=True)
    assert info["prior"] is None and info["E"] is not None
