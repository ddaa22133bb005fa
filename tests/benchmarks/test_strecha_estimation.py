"""benchmarks/strecha_estimation.py: its two network-only rows score what they say they do."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from bclfilter.bench.evaluation import network_only_pose
from bclfilter.weights import load_model
from tests.benchmarks.helpers import benchmark_script
from tests.helpers import two_camera_pixels

pytestmark = pytest.mark.slow  # a one-off benchmark script's test


def _pair(n=400, seed=0):
    """A pair of the script's layout (pixels, DMatch list) with two different cameras."""
    p1, p2, K1, K2, R, t = two_camera_pixels(n, seed)
    dm = [cv2.DMatch(i, i, 0.0) for i in range(n)]
    return dict(name="synthetic:0-1", fi=(p1,), fj=(p2,), dm=dm, K1=K1, K2=K2, R=R, t=t)


def test_network_row_is_the_papers_protocol_on_each_cameras_normalized_points(monkeypatch):
    monkeypatch.delenv("BCLFILTER_WEIGHTS", raising=False)
    p = _pair()
    with benchmark_script("strecha_estimation") as se:
        R, t = se.run_method("network", p)
    # the same forward on coordinates normalized by hand, each image with its own K
    h = [np.linalg.solve(K, np.c_[x, np.ones(len(x))].T).T[:, :2]
         for x, K in ((p["fi"][0], p["K1"]), (p["fj"][0], p["K2"]))]
    x = np.c_[h[0], h[1]]
    with torch.no_grad():
        out = load_model()(torch.tensor(x, dtype=torch.float32)[None])
    R_ref, t_ref = network_only_pose(out.E_hat[0].double().numpy(), x,
                                     out.residuals[0].double().numpy())
    assert R is not None and R_ref is not None
    np.testing.assert_allclose(R, R_ref, atol=1e-9)
    np.testing.assert_allclose(np.ravel(t), np.ravel(t_ref), atol=1e-9)


def test_network_pipeline_row_scores_a_fallback_as_a_failure_and_lists_it(monkeypatch):
    import bclfilter

    p = _pair()
    calls = []

    def fake(x1, x2, K1, cameraMatrix2=None, return_info=False, **kw):
        calls.append(kw)
        return np.eye(3), np.ones((len(x1), 1), np.uint8), {"fallback": "too few inliers",
                                                            "R": np.eye(3), "t": np.ones(3)}

    monkeypatch.setattr(bclfilter, "find_essential_bcl", fake)
    with benchmark_script("strecha_estimation") as se:
        se.FALLBACKS.clear()
        assert se.run_method("network-pipeline", p) == (None, None)
        assert se.FALLBACKS == ["synthetic:0-1"]
        # the same answer without the fallback flag is the pipeline's pose
        monkeypatch.setattr(bclfilter, "find_essential_bcl",
                            lambda *a, **kw: (np.eye(3), None, {"fallback": None, "R": np.eye(3),
                                                                "t": np.ones(3)}))
        R, t = se.run_method("network-pipeline", p)
    assert calls == [{"refine": None}]
    np.testing.assert_array_equal(R, np.eye(3))
