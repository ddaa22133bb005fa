"""bclfilter.pipeline.refine: which points the estimator sees, the refit on all points, the
never-worse selection between the guided and a plain run, the narrow guided runs."""

import cv2
import numpy as np
import pytest

from bclfilter.geometry import essential_from_pose, essential_projection, rotation_error_deg
from bclfilter.pipeline import PipelineConfig, estimate_normalized, msac_score, verify
from bclfilter.pipeline.refine import (
    Model,
    blend_ranks,
    narrow_guided,
    ordering_uninformative,
    refit,
    select_candidates,
)
from bclfilter.robust import get_backend
from tests.helpers import (
    adversarial_net,
    generated_pair,
    normalized_pair,
    oracle_net,
    random_order_net,
)

CONFIG = PipelineConfig()

pytestmark = pytest.mark.usefixtures("one_thread")


def _pair(seed, n=400, inlier_ratio=0.3, noise_px=0.5):
    """A generated pair with a 1 px threshold: ``(pair, x1, x2, threshold, f)``."""
    return normalized_pair(seed, n, inlier_ratio, noise_px, threshold_px=1.0)


def rot_err(r, p):
    return float(rotation_error_deg(r.R, p.R))


# --------------------------------------------------------------------------- candidate sets


def test_default_sees_the_best_ranked_subset():
    p, x1, x2, th, f = _pair(2, n=2000)
    r = estimate_normalized(oracle_net(p), x1, x2, th, focal=f)
    assert r.backend == "BCLNET+POSELIB"
    accepted = np.flatnonzero(r.probabilities > 0.5)
    assert len(r.candidates) == min(2000, max(2000 // 4, CONFIG.top_min,
                                              int(np.ceil(CONFIG.top_verified * len(accepted)))))
    assert np.isin(accepted, r.candidates).all()   # the oracle's best-ranked points
    assert p.is_inlier[accepted].mean() > 0.95


def test_blend_ranks_is_the_mean_rank_fraction_of_both():
    prob = np.array([0.9, 0.1, 0.5, 0.3])
    quality = np.array([0.0, 1.0, 0.8, 0.2])          # the matcher's order is nearly reversed
    b = blend_ranks(prob, quality)
    np.testing.assert_allclose(b, [(4 + 1) / 8, (1 + 4) / 8, (3 + 3) / 8, (2 + 2) / 8])
    np.testing.assert_allclose(blend_ranks(prob, prob), [1.0, 0.25, 0.75, 0.5])
    # scale-free: any monotone change of either input leaves the blend as it is
    np.testing.assert_allclose(blend_ranks(prob ** 3, np.exp(quality)), b)


def test_match_quality_ranks_the_points_poselib_sees():
    # a random-order network: alone, its ranking is seen to be uninformative and a plain run
    # on all points competes; the matcher's confidence (higher for the true inliers) fixes that
    p, x1, x2, th, f = _pair(6, n=2000, inlier_ratio=0.25)
    quality = np.where(p.is_inlier, 1.0, 0.0) + np.random.default_rng(1).uniform(0, 0.5, 2000)
    config = CONFIG.replace(clean_inlier_ratio=None)
    alone = estimate_normalized(random_order_net(), x1, x2, th, focal=f, config=config)
    assert "uninformative ranking" in alone.selection["reason"]
    # by default: every point, sampled in the blended order
    blended = estimate_normalized(random_order_net(), x1, x2, th, focal=f, config=config,
                                  quality=quality)
    assert len(blended.candidates) == 2000 and rot_err(blended, p) < 1.0
    assert blended.selection is None or "uninformative" not in blended.selection["reason"]
    # within the network's top subset (its count, 1.25 x its ~1000 accepted): the subset
    # holds nearly every inlier, where a random subset of that size would hold 62 %
    top = estimate_normalized(random_order_net(), x1, x2, th, focal=f, config=config,
                              quality=quality, candidates="top")
    share = p.is_inlier[top.candidates].sum() / p.is_inlier.sum()
    assert len(top.candidates) < 1300 and share > 0.9
    with pytest.raises(ValueError, match="match-quality"):
        estimate_normalized(random_order_net(), x1, x2, th, quality=quality[:10])


def test_top_candidates_widen_to_the_network_verified_count():
    n, kept = 2000, np.arange(500)
    rng = np.random.default_rng(0)
    for accepted, want in ((100, 500), (480, 600), (900, 1125), (1900, 2000)):
        prob = rng.uniform(0.0, 0.5, n)
        top = rng.choice(n, accepted, replace=False)
        prob[top] = rng.uniform(0.51, 1.0, accepted)
        mode, cand = select_candidates("auto", "POSELIB", n, kept, prob, CONFIG)
        assert mode == "top" and len(cand) == want
        # the best-ranked ones, every accepted point among them
        assert np.all(prob[cand].min() >= np.delete(prob, cand).max(initial=0.0))
        assert np.isin(top, cand).all()
    former = CONFIG.replace(top_verified=0.0)                       # the former rule: N / 4
    assert len(select_candidates("top", "POSELIB", n, kept, prob, former)[1]) == 500
    assert len(select_candidates("top", "POSELIB", 300, kept[:75], prob[:300], former)[1]) == 300


def test_small_n_uses_all_points_in_order_for_named_methods():
    p, x1, x2, th, f = _pair(6, n=60, inlier_ratio=0.7)
    assert 32 <= 60 < CONFIG.small_n
    r = estimate_normalized(oracle_net(p), x1, x2, th, refine="RANSAC", focal=f)
    np.testing.assert_array_equal(r.candidates, np.arange(60))
    assert rot_err(r, p) < 2.0
    # (an inlier ratio between low_ and high_inlier_ratio: no plain run competes)
    p, x1, x2, th, f = _pair(6, n=400, inlier_ratio=0.25)
    r = estimate_normalized(oracle_net(p), x1, x2, th, refine="RANSAC", focal=f)
    assert r.selection is None
    assert len(r.candidates) == 100  # the kept N/4 above small_n


# --------------------------------------------------------------------------------- the refit


def test_refit_is_at_least_as_accurate_on_noiseless_data():
    p, x1, x2, th, f = _pair(3, n=300, inlier_ratio=1.0, noise_px=0.0)
    # the candidates' model, slightly off (as from a few noisy candidates)
    small = cv2.Rodrigues(np.array([0.002, -0.001, 0.0015]))[0]
    E0 = essential_from_pose(small @ p.R, p.t)
    start = Model(E0 / np.linalg.norm(E0), small @ p.R, p.t)
    out = refit(start, x1, x2, th, CONFIG)
    assert rotation_error_deg(out.R, p.R) < rotation_error_deg(start.R, p.R)
    assert rotation_error_deg(out.R, p.R) < 1e-3
    assert msac_score(out.E, x1, x2, th) <= msac_score(start.E, x1, x2, th)


# ------------------------------------------------------------------- never worse than plain


def test_never_worse_on_a_random_order_network():
    p, x1, x2, th, f = _pair(4, n=600, inlier_ratio=0.35)
    r = estimate_normalized(random_order_net(high=0.5), x1, x2, th, focal=f)
    assert r.selection is not None and "ranking" in r.selection["reason"]
    plain = estimate_normalized(None, x1, x2, th, focal=f)  # the estimator alone
    assert msac_score(r.E, x1, x2, th) <= msac_score(plain.E, x1, x2, th) * 1.05
    assert rot_err(r, p) < 2.0


def test_never_worse_on_a_high_inlier_set():
    p, x1, x2, th, f = _pair(5, n=500, inlier_ratio=0.9)
    # the rule behind the network: the clean-input shortcut would answer before it
    r = estimate_normalized(oracle_net(p), x1, x2, th, focal=f,
                            config=CONFIG.replace(clean_inlier_ratio=None))
    assert r.selection is not None and r.selection["reason"].startswith("high inlier ratio")
    assert r.selection["kept"] in ("guided", "plain") and r.selection["ms"] >= 0
    assert rot_err(r, p) < 1.0


def test_a_suspect_guided_model_yields_to_clearly_more_support():
    p, x1, x2, th, f = _pair(12, n=2000, inlier_ratio=0.4)
    r = estimate_normalized(adversarial_net(p), x1, x2, th, focal=f)
    assert r.selection is not None and r.selection["reason"].startswith("low inlier ratio")
    assert r.selection["kept"] == "plain" and rot_err(r, p) < 2.0
    # the same pair when the plain model would need 1e9 times the inliers: the guided stays
    r = estimate_normalized(adversarial_net(p), x1, x2, th, focal=f,
                            config=CONFIG.replace(low_ratio_margin=1e9))
    assert r.selection["kept"] == "guided"
    # a confidently adversarial network (accepts every outlier): the widened subset holds
    # inliers too, the ranking check sees through it and the pose is still right
    r = estimate_normalized(adversarial_net(p, 0.9), x1, x2, th, focal=f)
    assert r.selection is not None and "ranking" in r.selection["reason"]
    assert r.selection["kept"] == "plain" and rot_err(r, p) < 2.0


def test_ordering_check_reasons():
    inl = np.zeros(400, bool)
    inl[:100] = True
    good = np.where(inl, 0.9, 0.1)
    assert ordering_uninformative(good, inl, CONFIG) is None
    assert "small N" in ordering_uninformative(good[:50], inl[:50], CONFIG)
    assert "degenerate" in ordering_uninformative(np.full(400, 0.3), inl, CONFIG)
    assert "high inlier" in ordering_uninformative(good, np.ones(400, bool), CONFIG)
    assert "uninformative" in ordering_uninformative(1 - good, inl, CONFIG)
    few = np.zeros(400, bool)
    few[:10] = True   # the guided model explains 2.5 % of the points: suspect
    assert "low inlier ratio" in ordering_uninformative(np.where(few, 0.9, 0.1), few, CONFIG)
    # the threshold is high_inlier_ratio of the guided model's inliers over all points
    below = np.arange(400) < int(400 * CONFIG.high_inlier_ratio) - 1
    assert ordering_uninformative(np.where(below, 0.9, 0.1), below, CONFIG) is None
    at = np.arange(400) < int(400 * CONFIG.high_inlier_ratio)
    assert "high inlier" in ordering_uninformative(np.where(at, 0.9, 0.1), at, CONFIG)


# ----------------------------------------------------------------------- narrow guided runs


def _narrow_case(seed=3):
    """A pair with 2 % inliers (about 5 % with the outliers that fall within the label's
    threshold by chance) whose ranking puts every labelled inlier in the best 250 of 2000,
    then 250 outliers: the top N/4 holds half the inliers' share of the top N/8. Outliers are
    uniform (no locally consistent lies that a wrong E could explain).

    Returns ``(pair, x1, x2, threshold, f, labelled inliers (N,), ranking (N,))``."""
    p = generated_pair(seed, n_points=2000, inlier_ratio=0.02, noise_px=0.5,
                       outlier_mix=(1, 0, 0))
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
    p, x1, x2, th, f, inl, rank = _narrow_case()
    assert 30 <= inl.sum() <= 150
    wrong = Model(essential_projection(np.random.default_rng(0).normal(size=(3, 3))))
    best, subset, which = narrow_guided(get_backend("POSELIB", focal=f), wrong, x1, x2, th,
                                        rank, 0.999, 10000, CONFIG)
    assert which in ("top N/8", "top N/16")
    assert len(subset) == {"top N/8": 250, "top N/16": 125}[which]
    assert set(subset) <= set(np.argsort(-rank, kind="stable")[:250])
    found = verify(best.E, x1, x2, th)
    assert found[inl].mean() > 0.9 and found[~inl].mean() < 0.01


def test_narrow_guided_runs_keep_a_better_guided_model():
    p, x1, x2, th, f, inl, rank = _narrow_case()
    true = Model(np.asarray(p.E, np.float64) / np.linalg.norm(p.E))
    rank = (~inl).astype(float)  # adversarial: the narrow subsets hold outliers only
    best, subset, which = narrow_guided(get_backend("POSELIB", focal=f), true, x1, x2, th,
                                        rank, 0.999, 10000, CONFIG)
    assert which == "top" and subset is None and best is true


def test_narrow_guided_runs_try_each_subset_size_once():
    p, x1, x2, th, f = normalized_pair(0, n=300, inlier_ratio=0.3)
    sizes = []

    class Recorder:
        name = "POSELIB"

        def estimate(self, a, b, threshold, **kw):
            sizes.append(len(a))
            return get_backend("POSELIB", focal=f).estimate(a, b, threshold, **kw)

    wrong = Model(essential_projection(np.random.default_rng(0).normal(size=(3, 3))))
    narrow_guided(Recorder(), wrong, x1, x2, th, np.linspace(1, 0, 300), 0.999, 1000,
                  CONFIG)
    assert sizes == [CONFIG.narrow_min]  # 300 // 8 and 300 // 16 are both below the floor
