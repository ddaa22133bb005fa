"""Robust estimation v2: PoseLib default, refit, never-worse selection, method semantics."""

import sys
import warnings

import cv2
import numpy as np
import pytest
import torch
from torch import nn

import bclfilter
from bclfilter import pipeline
from bclfilter.api import BCLFilterWarning
from bclfilter.data.synthetic import SyntheticConfig, generate_pairs
from bclfilter.estimators import PoseLibBackend, essential_from_Rt, get_backend
from bclfilter.geometry import rotation_error_deg
from bclfilter.model import BCLNet, BCLNetConfig, BCLNetOutput
from bclfilter.pipeline import _Model, estimate_normalized, msac_score, refit, verify


def _pair(seed, n=400, inlier_ratio=0.3, noise=0.5):
    p = generate_pairs(seed, 1, SyntheticConfig.from_dict(
        {"n_points": n, "inlier_ratio": inlier_ratio, "noise_px": noise}))[0]
    f = np.mean([p.K1[0, 0], p.K1[1, 1], p.K2[0, 0], p.K2[1, 1]])
    return p, p.xs[:, :2].astype(np.float64), p.xs[:, 2:].astype(np.float64), 1.0 / f, f


class RankNet(BCLNet):
    """Stands in for BCLNet with a chosen per-point score (the ranking under test)."""

    def __init__(self, scores_fn):
        nn.Module.__init__(self)  # no network: only the interface the pipeline uses
        self.config = BCLNetConfig()
        self.scores_fn = scores_fn
        self.dummy = nn.Parameter(torch.zeros(1))

    def forward(self, x):
        b, n, _ = x.shape
        s = torch.stack([torch.as_tensor(self.scores_fn(x[i].double().numpy()))
                         for i in range(b)]).float()
        idx = torch.argsort(-s, dim=1)
        return BCLNetOutput(logits=[], kept=[idx[:, : n // 2], idx[:, : n // 4]],
                            E_hat=torch.eye(3).expand(b, 3, 3), residuals=1 - s, scores=s,
                            eight_point_weights=torch.ones(b, n // 4))


def oracle(p):
    """Scores 0.9 for true inliers, 0.1 otherwise (a perfect ranking)."""
    return RankNet(lambda x: np.where(p.is_inlier, 0.9, 0.1))


def random_order(seed=0, high=1.0):
    """Random probabilities in [0, high) (below 0.5: the verification accepts none, so the
    PoseLib subset is the plain top max(N/4, 400))."""
    return RankNet(lambda x: np.random.default_rng(seed).uniform(high=high, size=len(x)))


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def rot_err(r, p):
    return float(rotation_error_deg(r.R, p.R))


@pytest.mark.parametrize("refine", ["POSELIB", "RANSAC", "USAC_MAGSAC", "USAC_PROSAC",
                                    "USAC_PARALLEL", "LMEDS"])
def test_each_path_with_an_oracle_network(refine):
    p, x1, x2, th, f = _pair(1, inlier_ratio=0.5 if refine == "LMEDS" else 0.3)
    r = estimate_normalized(oracle(p), x1, x2, th, refine=refine, focal=f)
    assert r.fallback is None and r.backend == f"BCLNET+{refine}"
    assert r.R.shape == (3, 3) and r.t.shape == (3,)
    np.testing.assert_allclose(essential_from_Rt(r.R, r.t), r.E, atol=1e-9)
    np.testing.assert_array_equal(r.inliers, verify(r.E, x1, x2, th))  # documented mask
    assert rot_err(r, p) < 1.0
    assert r.inliers[p.is_inlier].mean() > 0.85 and r.inliers[~p.is_inlier].mean() < 0.05


def test_default_sees_the_best_ranked_subset():
    p, x1, x2, th, f = _pair(2, n=2000)
    r = estimate_normalized(oracle(p), x1, x2, th, focal=f)
    assert r.backend == "BCLNET+POSELIB"
    accepted = np.flatnonzero(r.probabilities > 0.5)
    assert len(r.candidates) == min(2000, max(2000 // 4, pipeline.TOP_MIN,
                                              int(np.ceil(pipeline.TOP_VERIFIED * len(accepted)))))
    assert np.isin(accepted, r.candidates).all()   # the oracle's best-ranked points
    assert p.is_inlier[accepted].mean() > 0.95


def test_refit_is_at_least_as_accurate_on_noiseless_data():
    p, x1, x2, th, f = _pair(3, n=300, inlier_ratio=1.0, noise=0.0)
    # the candidates' model, slightly off (as from a few noisy candidates)
    small = cv2.Rodrigues(np.array([0.002, -0.001, 0.0015]))[0]
    start = _Model(essential_from_Rt(small @ p.R, p.t), small @ p.R, p.t)
    out = refit(start, x1, x2, th)
    assert rotation_error_deg(out.R, p.R) < rotation_error_deg(start.R, p.R)
    assert rotation_error_deg(out.R, p.R) < 1e-3
    assert msac_score(out.E, x1, x2, th) <= msac_score(start.E, x1, x2, th)


def test_never_worse_on_a_random_order_network():
    p, x1, x2, th, f = _pair(4, n=600, inlier_ratio=0.35)
    r = estimate_normalized(random_order(high=0.5), x1, x2, th, focal=f)
    assert r.selection is not None and "ranking" in r.selection["reason"]
    plain = estimate_normalized(None, x1, x2, th, focal=f)  # the estimator alone
    assert msac_score(r.E, x1, x2, th) <= msac_score(plain.E, x1, x2, th) * 1.05
    assert rot_err(r, p) < 2.0


def test_never_worse_on_a_high_inlier_set():
    p, x1, x2, th, f = _pair(5, n=500, inlier_ratio=0.9)
    r = estimate_normalized(oracle(p), x1, x2, th, focal=f)
    assert r.selection is not None and r.selection["reason"].startswith("high inlier ratio")
    assert r.selection["kept"] in ("guided", "plain") and r.selection["ms"] >= 0
    assert rot_err(r, p) < 1.0


def adversarial(p, outlier_score=0.45):
    """Ranks every outlier above every inlier (the guided model sees outliers only, as long as
    the verification accepts none: ``outlier_score`` < 0.5)."""
    return RankNet(lambda x: np.where(p.is_inlier, 0.1, outlier_score))


def test_a_suspect_guided_model_yields_to_clearly_more_support(monkeypatch):
    p, x1, x2, th, f = _pair(12, n=2000, inlier_ratio=0.4)
    r = estimate_normalized(adversarial(p), x1, x2, th, focal=f)
    assert r.selection is not None and r.selection["reason"].startswith("low inlier ratio")
    assert r.selection["kept"] == "plain" and rot_err(r, p) < 2.0
    # the same pair when the plain model would need 1e9 times the inliers: the guided stays
    monkeypatch.setattr(pipeline, "LOW_RATIO_MARGIN", 1e9)
    r = estimate_normalized(adversarial(p), x1, x2, th, focal=f)
    assert r.selection["kept"] == "guided"
    # a confidently adversarial network (accepts every outlier): the widened subset holds
    # inliers too, the ranking check sees through it and the pose is still right
    monkeypatch.undo()
    r = estimate_normalized(adversarial(p, 0.9), x1, x2, th, focal=f)
    assert r.selection is not None and "ranking" in r.selection["reason"]
    assert r.selection["kept"] == "plain" and rot_err(r, p) < 2.0


def test_ordering_check_reasons():
    inl = np.zeros(400, bool)
    inl[:100] = True
    good = np.where(inl, 0.9, 0.1)
    assert pipeline.ordering_uninformative(good, inl, 100) is None
    assert "small N" in pipeline.ordering_uninformative(good[:50], inl[:50], 100)
    assert "degenerate" in pipeline.ordering_uninformative(np.full(400, 0.3), inl, 100)
    assert "high inlier" in pipeline.ordering_uninformative(good, np.ones(400, bool), 100)
    assert "uninformative" in pipeline.ordering_uninformative(1 - good, inl, 100)
    few = np.zeros(400, bool)
    few[:10] = True   # the guided model explains 2.5 % of the points: suspect
    assert "low inlier ratio" in pipeline.ordering_uninformative(np.where(few, 0.9, 0.1), few,
                                                                 100)
    # the threshold is HIGH_INLIER_RATIO of the guided model's inliers over all points
    below = np.arange(400) < int(400 * pipeline.HIGH_INLIER_RATIO) - 1
    assert pipeline.ordering_uninformative(np.where(below, 0.9, 0.1), below, 100) is None
    at = np.arange(400) < int(400 * pipeline.HIGH_INLIER_RATIO)
    assert "high inlier" in pipeline.ordering_uninformative(np.where(at, 0.9, 0.1), at, 100)


def test_small_n_uses_all_points_in_order_for_named_methods():
    p, x1, x2, th, f = _pair(6, n=60, inlier_ratio=0.7)
    assert 32 <= 60 < pipeline.SMALL_N
    r = estimate_normalized(oracle(p), x1, x2, th, refine="RANSAC", focal=f)
    np.testing.assert_array_equal(r.candidates, np.arange(60))
    assert rot_err(r, p) < 2.0
    # (an inlier ratio between LOW_ and HIGH_INLIER_RATIO: no plain run competes)
    p, x1, x2, th, f = _pair(6, n=400, inlier_ratio=0.25)
    r = estimate_normalized(oracle(p), x1, x2, th, refine="RANSAC", focal=f)
    assert r.selection is None
    assert len(r.candidates) == 100  # the kept N/4 above SMALL_N


def _scene(n=200, seed=7):
    p, *_ = _pair(seed, n=n, inlier_ratio=0.5)
    return p


def test_method_semantics_in_the_api():
    p = _scene()
    model = oracle(p)
    kw = dict(model=None, return_info=True)
    filt = bclfilter.BCLFilter(model=model.eval())
    # not naming a method: the default (PoseLib); naming one: that estimator
    *_, info = filt.find_essential(p.kp1, p.kp2, p.K1, p.K2, return_info=True)
    assert info["backend"] == "BCLNET+POSELIB" and info["R"] is not None
    for flag, name in ((cv2.RANSAC, "RANSAC"), (cv2.USAC_MAGSAC, "USAC_MAGSAC"),
                       (cv2.USAC_PARALLEL, "USAC_PARALLEL"), (cv2.LMEDS, "LMEDS")):
        *_, info = filt.find_essential(p.kp1, p.kp2, p.K1, p.K2, method=flag,
                                       return_info=True)
        assert info["backend"] == f"BCLNET+{name}", name
        assert info["fallback"] is None
    del kw


def test_every_fallback_warns_and_runs_the_named_method():
    p = _scene()
    filt = bclfilter.BCLFilter(model=oracle(p).eval())
    with pytest.warns(BCLFilterWarning, match="fallback to USAC_MAGSAC"):
        *_, info = filt.find_essential(p.kp1[:20], p.kp2[:20], p.K1, p.K2,
                                       method=cv2.USAC_MAGSAC, return_info=True)
    assert info["backend"] == "USAC_MAGSAC" and "N=20 < 32" in info["fallback"]
    with pytest.warns(BCLFilterWarning, match="fallback to POSELIB"):
        *_, info = filt.find_essential(p.kp1[:20], p.kp2[:20], p.K1, p.K2, return_info=True)
    # a degenerate network result (network-only path) warns too
    bad = RankNet(lambda x: np.full(len(x), 0.5))
    with pytest.warns(BCLFilterWarning, match="degenerate"):
        bclfilter.BCLFilter(model=bad.eval()).find_essential(p.kp1, p.kp2, p.K1, p.K2,
                                                             refine=None)
    # no warning when nothing fell back
    with warnings.catch_warnings():
        warnings.simplefilter("error", BCLFilterWarning)
        filt.find_essential(p.kp1, p.kp2, p.K1, p.K2)


def test_usac_parallel_by_name_and_flag():
    p, x1, x2, th, f = _pair(8)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # OpenCV's parallel USAC is reproducible only on one thread (measured:
    try:                  # on two, 4 runs in 12 ended at 13.5 deg instead of 0.7)
        r = estimate_normalized(oracle(p), x1, x2, th, refine="USAC_PARALLEL", focal=f)
    finally:
        cv2.setNumThreads(threads)
    assert r.backend == "BCLNET+USAC_PARALLEL" and rot_err(r, p) < 2.0
    E, mask = bclfilter.find_essential_bcl(p.kp1, p.kp2, p.K1, cv2.USAC_PARALLEL,
                                           cameraMatrix2=p.K2, model=oracle(p).eval())
    assert E.shape == (3, 3) and mask.shape == (len(p.kp1), 1)


def test_poselib_absent_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "poselib", None)  # import poselib -> ImportError
    with pytest.raises(ImportError, match=r"pip install poselib==2\.0\.5"):
        PoseLibBackend()
    p, x1, x2, th, f = _pair(9, n=100)
    with pytest.raises(ImportError, match="PoseLib"):
        estimate_normalized(oracle(p), x1, x2, th, focal=f)


def test_keypoint_prior_in_filter_matches():
    from bclfilter.adalam import keypoint_prior, match_scores

    p = _scene(n=300, seed=10)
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
    filt = bclfilter.BCLFilter(model=oracle(p).eval())
    kept, info = filt.filter_matches(kp1, kp2, knn, p.K1, p.K2, return_info=True)
    assert info["prior"] == "AdaLAM (ratio)" and info["E"] is not None
    assert np.asarray(info["mask"])[p.is_inlier].mean() > 0.8
    # coordinates-only input keeps working, without a prior
    _, info = filt.filter_matches(p.kp1, p.kp2, pairs, p.K1, p.K2, return_info=True)
    assert info["prior"] is None and info["E"] is not None
