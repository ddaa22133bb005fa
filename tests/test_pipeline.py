import cv2
import numpy as np
import pytest
import torch
from torch import nn

from bclfilter.data.synthetic import SyntheticConfig, generate_pairs
from bclfilter.estimators import get_backend
from bclfilter.model import BCLNet, BCLNetConfig, BCLNetOutput
from bclfilter.pipeline import (
    MIN_CANDIDATES,
    PixelFrameBackend,
    essential_projection,
    estimate_normalized,
    estimate_normalized_batch,
    verify,
)


def _pair(seed, n=200, inlier_ratio=0.5):
    p = generate_pairs(seed, 1, SyntheticConfig.from_dict(
        {"n_points": n, "inlier_ratio": inlier_ratio, "noise_px": 0.5}))[0]
    f = np.mean([p.K1[0, 0], p.K1[1, 1], p.K2[0, 0], p.K2[1, 1]])
    return p, p.xs[:, :2].astype(np.float64), p.xs[:, 2:].astype(np.float64), 2.0 / f, f


class OracleNet(nn.Module):
    """Stands in for BCLNet: E_hat is a given matrix, scores follow from it, kept = best N/4."""

    def __init__(self, E):
        super().__init__()
        self.config = BCLNetConfig()
        self.E = torch.as_tensor(np.asarray(E), dtype=torch.float32)
        self.dummy = nn.Parameter(torch.zeros(1))
        self.calls = 0

    def forward(self, x):
        from bclfilter.geometry import symmetric_epipolar_distance

        self.calls += 1
        b, n, _ = x.shape
        E = self.E.expand(b, 3, 3)
        res = symmetric_epipolar_distance(x, E)
        scores = 1e-4 / (1e-4 + res)
        idx0 = torch.argsort(res, dim=1)[:, : n // 2]
        idx1 = idx0[:, : n // 4]
        return BCLNetOutput(logits=[], kept=[idx0, idx1], E_hat=E, residuals=res, scores=scores,
                            eight_point_weights=torch.ones(b, n // 4))


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)  # the machine is shared; 2 threads under load spin for seconds


@pytest.fixture(scope="module")
def random_model():
    torch.manual_seed(0)
    return BCLNet(BCLNetConfig()).eval()


@pytest.mark.parametrize("refine", [None, "USAC_MAGSAC", "USAC_PROSAC", "RANSAC"])
def test_result_fields_and_mask_agrees_with_E(random_model, refine):
    p, x1, x2, th, f = _pair(1)
    r = estimate_normalized(random_model, x1, x2, th, refine=refine, focal=f)
    n = len(x1)
    assert r.E.shape == (3, 3) and r.E.dtype == np.float64
    assert np.linalg.norm(r.E) == pytest.approx(1.0)
    assert r.inliers.shape == (n,) and r.inliers.dtype == bool
    assert r.probabilities.shape == (n,) and r.probabilities.min() >= 0
    assert r.probabilities.max() <= 1
    assert r.kept.shape == (n // 4,) and r.kept.min() >= 0 and r.kept.max() < n
    # the final mask is the Sampson test of the returned E over all points, on every path
    np.testing.assert_array_equal(r.inliers, verify(r.E, x1, x2, th))
    assert set(r.timings) == {"network", "refine", "verify", "total"}
    if r.fallback is None:
        assert r.backend == ("BCLNET" if refine is None else f"BCLNET+{refine}")


def test_verify_is_opencvs_ransac_rule():
    _, x1, x2, th, _ = _pair(2)
    E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), cv2.RANSAC, 0.999, th)
    agree = (verify(E[:3], x1, x2, th) == (mask.ravel() > 0)).mean()
    assert agree >= 0.995  # OpenCV computes the error in float; a borderline point may differ


def test_network_only_path_with_a_good_network():
    p, x1, x2, th, f = _pair(3)
    net = OracleNet(p.E)
    r = estimate_normalized(net, x1, x2, th, refine=None, focal=f)
    assert r.fallback is None and r.backend == "BCLNET"
    E_proj = essential_projection(p.E)
    assert min(np.abs(r.E - E_proj).max(), np.abs(r.E + E_proj).max()) < 1e-5
    s = np.linalg.svd(r.E, compute_uv=False)
    np.testing.assert_allclose(s, [2 ** -0.5, 2 ** -0.5, 0], atol=1e-9)
    assert r.inliers[p.is_inlier].mean() > 0.8
    assert r.candidates.size == 0


@pytest.mark.parametrize("refine,candidates,expect", [
    ("USAC_MAGSAC", "auto", "kept"), ("USAC_MAGSAC", "verified", "verified"),
    ("USAC_MAGSAC", "union", "union"), ("USAC_PROSAC", "auto", "all"), ("RANSAC", "all", "all")])
def test_refinement_candidates(refine, candidates, expect):
    p, x1, x2, th, f = _pair(4)
    net = OracleNet(p.E)
    r = estimate_normalized(net, x1, x2, th, refine=refine, candidates=candidates, focal=f)
    assert r.fallback is None and r.backend == f"BCLNET+{refine}"
    want = {"verified": np.flatnonzero(r.probabilities > 0.5), "kept": np.sort(r.kept),
            "all": np.arange(len(x1)),
            "union": np.union1d(r.kept, np.flatnonzero(r.probabilities > 0.5))}[expect]
    np.testing.assert_array_equal(r.candidates, want)
    assert r.inliers[p.is_inlier].mean() > 0.8


def test_too_few_verified_candidates_use_the_kept_set():
    p, x1, x2, th, f = _pair(5, inlier_ratio=0.2)  # below HIGH_INLIER_RATIO: no plain run
    E_wrong = essential_projection(np.random.default_rng(0).normal(size=(3, 3)))
    net = OracleNet(E_wrong)
    r = estimate_normalized(net, x1, x2, th, refine="USAC_MAGSAC", candidates="verified",
                            focal=f)
    assert 0 < (r.probabilities > 0.5).sum() < MIN_CANDIDATES  # the case under test
    assert r.fallback is None
    np.testing.assert_array_equal(r.candidates, np.sort(r.kept))


def test_fallback_without_model():
    _, x1, x2, th, f = _pair(6)
    r = estimate_normalized(None, x1, x2, th, focal=f, no_model_reason="no weights here")
    assert r.fallback == "no weights here" and r.backend == "POSELIB"
    assert r.kept.size == 0
    np.testing.assert_array_equal(r.probabilities, r.inliers.astype(float))
    np.testing.assert_array_equal(r.inliers, verify(r.E, x1, x2, th))


def test_fallback_below_the_network_minimum():
    p, x1, x2, th, f = _pair(7, n=200)
    net = OracleNet(p.E)
    r = estimate_normalized(net, x1[:20], x2[:20], th, focal=f)
    assert net.calls == 0
    assert r.fallback.startswith("too few correspondences for BCLNet: N=20 < 32")
    assert r.backend == "POSELIB"


@pytest.mark.parametrize("E_bad,reason", [(np.full((3, 3), np.nan), "non-finite"),
                                          (None, "verified inliers")])
def test_fallback_on_a_degenerate_network_result(E_bad, reason):
    p, x1, x2, th, f = _pair(8)
    if E_bad is None:  # a valid essential matrix no point agrees with
        E_bad = essential_projection(np.array([[0, 0, 0], [0, 0, -1.0], [0, 1, 0]]) + 1e-3)
        x2 = x2 + 0.5
    r = estimate_normalized(OracleNet(E_bad), x1, x2, th, refine=None, focal=f)
    assert r.fallback.startswith("degenerate BCLNET result") and reason in r.fallback
    assert r.backend == "POSELIB"
    assert r.kept.shape == (len(x1) // 4,)  # the network's outputs are still reported


def test_batch_equals_per_pair_and_groups_by_n():
    torch.manual_seed(1)
    model = BCLNet(BCLNetConfig()).eval().double()  # float64: no batched-kernel rounding
    calls = []
    model.register_forward_hook(lambda m, i, o: calls.append(tuple(i[0].shape)))
    pairs, ths, fs = [], [], []
    for seed, n in ((10, 160), (11, 120), (12, 160), (13, 20)):
        _, x1, x2, th, f = _pair(seed, n=n)
        pairs.append((x1, x2))
        ths.append(th)
        fs.append(f)
    batch = estimate_normalized_batch(model, pairs, ths, focals=fs)
    assert sorted(calls) == [(1, 120, 4), (2, 160, 4)]  # one forward per N; N=20 skips it
    for (x1, x2), th, f, b in zip(pairs, ths, fs, batch):
        one = estimate_normalized(model, x1, x2, th, focal=f)
        assert (b.fallback is None) == (one.fallback is None) and b.backend == one.backend
        np.testing.assert_allclose(b.E, one.E, atol=1e-9)
        np.testing.assert_array_equal(b.inliers, one.inliers)
        np.testing.assert_array_equal(b.kept, one.kept)
        np.testing.assert_allclose(b.probabilities, one.probabilities, atol=1e-9)


def test_batch_argument_checks(random_model):
    _, x1, x2, th, _ = _pair(14)
    with pytest.raises(ValueError, match=r"one threshold or 2"):
        estimate_normalized_batch(random_model, [(x1, x2), (x1, x2)], [th, th, th])
    with pytest.raises(ValueError, match=r"same shape \(N, 2\)"):
        estimate_normalized_batch(random_model, [(x1, x2[:-1])], th)
    with pytest.raises(ValueError, match="unknown estimator backend"):
        estimate_normalized(random_model, x1, x2, th, refine="NOPE")
    with pytest.raises(ValueError, match="candidates must be"):
        estimate_normalized(random_model, x1, x2, th, candidates="some")


def test_device_must_be_the_models(random_model):
    _, x1, x2, th, _ = _pair(15)
    with pytest.raises(ValueError, match="the model is on cpu"):
        estimate_normalized(random_model, x1, x2, th, device="meta")


def test_pixel_frame_backend_is_the_same_geometry():
    p, x1, x2, th, f = _pair(16, n=300)
    for method in ("RANSAC", "USAC_MAGSAC"):
        est = PixelFrameBackend(method, f).estimate(x1, x2, th, max_iters=2000)
        assert est.ok
        inl = verify(est.E, x1, x2, th)  # E is in the normalised frame
        assert inl[p.is_inlier].mean() > 0.8 and p.is_inlier[inl].mean() > 0.9
    # RANSAC is scale-invariant: the same answer as OpenCV on the normalised points
    a = PixelFrameBackend("RANSAC", f).estimate(x1, x2, th)
    b = get_backend("RANSAC").estimate(x1, x2, th)
    assert (a.inliers == b.inliers).mean() > 0.99


def test_pixel_frame_prosac_maps_the_mask_back():
    p, x1, x2, th, f = _pair(17, n=300)
    order = np.argsort(~p.is_inlier, kind="stable")  # true inliers first
    est = PixelFrameBackend("USAC_PROSAC", f).estimate(x1, x2, th, order=order)
    assert est.ok
    assert (est.inliers == verify(est.E, x1, x2, th)).mean() > 0.98
    assert est.inliers[p.is_inlier].mean() > 0.8


def test_pixel_frame_backend_failure_is_reported():
    est = PixelFrameBackend("USAC_MAGSAC", 500.0).estimate(np.zeros((3, 2)), np.zeros((3, 2)),
                                                           1e-3)
    assert not est.ok and "at least 5" in est.error and est.E is None


def test_top_candidates_widen_to_the_network_verified_count(monkeypatch):
    import bclfilter.pipeline as pipeline

    n, kept = 2000, np.arange(500)
    rng = np.random.default_rng(0)
    for accepted, want in ((100, 500), (480, 600), (900, 1125), (1900, 2000)):
        prob = rng.uniform(0.0, 0.5, n)
        top = rng.choice(n, accepted, replace=False)
        prob[top] = rng.uniform(0.51, 1.0, accepted)
        mode, cand = pipeline._candidates("auto", "POSELIB", n, kept, prob)
        assert mode == "top" and len(cand) == want
        # the best-ranked ones, every accepted point among them
        assert np.all(prob[cand].min() >= np.delete(prob, cand).max(initial=0.0))
        assert np.isin(top, cand).all()
    monkeypatch.setattr(pipeline, "TOP_VERIFIED", 0.0)            # the former rule: N / 4
    assert len(pipeline._candidates("top", "POSELIB", n, kept, prob)[1]) == 500
    assert len(pipeline._candidates("top", "POSELIB", 300, kept[:75], prob[:300])[1]) == 300


def _narrow_case(seed=3):
    """A pair with 2 % inliers (about 5 % with the outliers that fall within the label's
    threshold by chance) whose ranking puts every labelled inlier in the best 250 of 2000,
    then 250 outliers: the top N/4 holds half the inliers' share of the top N/8. Outliers are
    uniform (no locally consistent lies that a wrong E could explain)."""
    p = generate_pairs(seed, 1, SyntheticConfig.from_dict(
        {"n_points": 2000, "inlier_ratio": 0.02, "noise_px": 0.5, "outlier_mix": (1, 0, 0)}))[0]
    f = np.mean([p.K1[0, 0], p.K1[1, 1], p.K2[0, 0], p.K2[1, 1]])
    x1, x2, th = p.xs[:, :2].astype(np.float64), p.xs[:, 2:].astype(np.float64), 2.0 / f
    inl = p.ys < 1e-4
    rng = np.random.default_rng(seed)
    out = rng.permutation(np.flatnonzero(~inl))
    rank = rng.uniform(0.0, 0.5, len(inl))
    top = np.r_[np.flatnonzero(inl), out[:250 - inl.sum()]]
    rank[top] = rng.uniform(0.9, 1.0, len(top))
    rank[out[250 - inl.sum():500 - inl.sum()]] = rng.uniform(0.5, 0.9, 250)
    return p, x1, x2, th, f, inl, rank


def test_narrow_guided_runs_find_the_model_a_wrong_guided_one_missed():
    from bclfilter.pipeline import _Model, _narrow_guided

    p, x1, x2, th, f, inl, rank = _narrow_case()
    assert 30 <= inl.sum() <= 150
    wrong = _Model(essential_projection(np.random.default_rng(0).normal(size=(3, 3))))
    best, subset, which = _narrow_guided(get_backend("POSELIB", focal=f), wrong, x1, x2, th,
                                         rank, 0.999, 10000)
    assert which in ("top N/8", "top N/16")
    assert len(subset) == {"top N/8": 250, "top N/16": 125}[which]
    assert set(subset) <= set(np.argsort(-rank, kind="stable")[:250])
    found = verify(best.E, x1, x2, th)
    assert found[inl].mean() > 0.9 and found[~inl].mean() < 0.01


def test_narrow_guided_runs_keep_a_better_guided_model():
    from bclfilter.pipeline import _Model, _narrow_guided

    p, x1, x2, th, f, inl, rank = _narrow_case()
    true = _Model(np.asarray(p.E, np.float64) / np.linalg.norm(p.E))
    rank = (~inl).astype(float)  # adversarial: the narrow subsets hold outliers only
    best, subset, which = _narrow_guided(get_backend("POSELIB", focal=f), true, x1, x2, th,
                                         rank, 0.999, 10000)
    assert which == "top" and subset is None and best is true


def test_narrow_guided_runs_try_each_subset_size_once():
    from bclfilter.pipeline import NARROW_MIN, _Model, _narrow_guided

    p, x1, x2, th, f = _pair(0, n=300, inlier_ratio=0.3)
    sizes = []

    class Recorder:
        name = "POSELIB"

        def estimate(self, a, b, threshold, **kw):
            sizes.append(len(a))
            return get_backend("POSELIB", focal=f).estimate(a, b, threshold, **kw)

    wrong = _Model(essential_projection(np.random.default_rng(0).normal(size=(3, 3))))
    _narrow_guided(Recorder(), wrong, x1, x2, th, np.linspace(1, 0, 300), 0.999, 1000)
    assert sizes == [NARROW_MIN]  # 300 // 8 and 300 // 16 are both below the floor


def test_a_huge_threshold_is_every_point_not_an_overflow():
    """``threshold ** 2`` of 1e300 overflows a Python float; OpenCV takes such a threshold,
    so every point is an inlier and the MSAC score is the plain sum of distances."""
    from bclfilter.pipeline import msac_score, verify

    rng = np.random.default_rng(0)
    x1, x2 = rng.uniform(-1, 1, (20, 2)), rng.uniform(-1, 1, (20, 2))
    E = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 0]])
    assert verify(E, x1, x2, 1e300).all()
    assert np.isfinite(msac_score(E, x1, x2, 1e300))
