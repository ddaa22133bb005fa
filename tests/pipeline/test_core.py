"""bclfilter.pipeline.core: estimate_normalized on every path (network only, each refinement,
the fallbacks), the result's fields, argument checks."""

import numpy as np
import pytest
import torch

from bclfilter.geometry import essential_from_pose, essential_projection, rotation_error_deg
from bclfilter.pipeline import (
    PipelineConfig,
    estimate_normalized,
    estimate_normalized_batch,
    verify,
)
from tests.helpers import EssentialNet, normalized_pair, oracle_net

CONFIG = PipelineConfig()

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("refine", [None, "USAC_MAGSAC", "USAC_PROSAC", "RANSAC"])
def test_result_fields_and_mask_agrees_with_E(random_model, refine):
    p, x1, x2, th, f = normalized_pair(1)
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
    assert {"network", "refine", "verify", "total"} <= set(r.timings)
    assert set(r.timings) <= {"network", "refine", "verify", "total", "guided", "refit",
                              "compete"}
    parts = sum(r.timings.get(k, 0.0) for k in ("guided", "refit", "compete"))
    assert parts <= r.timings["refine"] + 1e-6
    if r.fallback is None:
        assert r.backend == ("BCLNET" if refine is None else f"BCLNET+{refine}")


@pytest.mark.parametrize("refine", ["POSELIB", "RANSAC", "USAC_MAGSAC", "USAC_PROSAC",
                                    "USAC_PARALLEL", "LMEDS"])
def test_each_refinement_with_an_oracle_network_finds_the_pose(refine):
    p, x1, x2, th, f = normalized_pair(1, n=400, inlier_ratio=0.5 if refine == "LMEDS" else 0.3,
                                       threshold_px=1.0)
    r = estimate_normalized(oracle_net(p), x1, x2, th, refine=refine, focal=f)
    assert r.fallback is None and r.backend == f"BCLNET+{refine}"
    assert r.R.shape == (3, 3) and r.t.shape == (3,)
    E = essential_from_pose(r.R, r.t)
    np.testing.assert_allclose(E / np.linalg.norm(E), r.E, atol=1e-9)
    np.testing.assert_array_equal(r.inliers, verify(r.E, x1, x2, th))  # documented mask
    assert float(rotation_error_deg(r.R, p.R)) < 1.0
    assert r.inliers[p.is_inlier].mean() > 0.85 and r.inliers[~p.is_inlier].mean() < 0.05


def test_network_only_path_with_a_good_network():
    p, x1, x2, th, f = normalized_pair(3)
    net = EssentialNet(p.E)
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
    p, x1, x2, th, f = normalized_pair(4)
    net = EssentialNet(p.E)
    r = estimate_normalized(net, x1, x2, th, refine=refine, candidates=candidates, focal=f)
    assert r.fallback is None and r.backend == f"BCLNET+{refine}"
    want = {"verified": np.flatnonzero(r.probabilities > 0.5), "kept": np.sort(r.kept),
            "all": np.arange(len(x1)),
            "union": np.union1d(r.kept, np.flatnonzero(r.probabilities > 0.5))}[expect]
    np.testing.assert_array_equal(r.candidates, want)
    assert r.inliers[p.is_inlier].mean() > 0.8


def test_too_few_verified_candidates_use_the_kept_set():
    p, x1, x2, th, f = normalized_pair(5, inlier_ratio=0.2)  # below high_inlier_ratio
    E_wrong = essential_projection(np.random.default_rng(0).normal(size=(3, 3)))
    net = EssentialNet(E_wrong)
    r = estimate_normalized(net, x1, x2, th, refine="USAC_MAGSAC", candidates="verified",
                            focal=f)
    assert 0 < (r.probabilities > 0.5).sum() < CONFIG.min_candidates  # the case under test
    assert r.fallback is None
    np.testing.assert_array_equal(r.candidates, np.sort(r.kept))


def test_fallback_without_model():
    _, x1, x2, th, f = normalized_pair(6)
    r = estimate_normalized(None, x1, x2, th, focal=f, no_model_reason="no weights here")
    assert r.fallback == "no weights here" and r.backend == "POSELIB"
    assert r.kept.size == 0
    np.testing.assert_array_equal(r.probabilities, r.inliers.astype(float))
    np.testing.assert_array_equal(r.inliers, verify(r.E, x1, x2, th))


def test_fallback_below_the_network_minimum():
    p, x1, x2, th, f = normalized_pair(7, n=200)
    net = EssentialNet(p.E)
    r = estimate_normalized(net, x1[:20], x2[:20], th, focal=f)
    assert net.calls == 0
    assert r.fallback.startswith("too few correspondences for BCLNet: N=20 < 32")
    assert r.backend == "POSELIB"


@pytest.mark.parametrize("E_bad,reason", [(np.full((3, 3), np.nan), "non-finite"),
                                          (None, "verified inliers")])
def test_fallback_on_a_degenerate_network_result(E_bad, reason):
    p, x1, x2, th, f = normalized_pair(8)
    if E_bad is None:  # a valid essential matrix no point agrees with
        E_bad = essential_projection(np.array([[0, 0, 0], [0, 0, -1.0], [0, 1, 0]]) + 1e-3)
        x2 = x2 + 0.5
    r = estimate_normalized(EssentialNet(E_bad), x1, x2, th, refine=None, focal=f)
    assert r.fallback.startswith("degenerate BCLNET result") and reason in r.fallback
    assert r.backend == "POSELIB"
    assert r.kept.shape == (len(x1) // 4,)  # the network's outputs are still reported


def test_batch_argument_checks(random_model):
    _, x1, x2, th, _ = normalized_pair(14)
    with pytest.raises(ValueError, match=r"one threshold or 2"):
        estimate_normalized_batch(random_model, [(x1, x2), (x1, x2)], [th, th, th])
    with pytest.raises(ValueError, match=r"same shape \(N, 2\)"):
        estimate_normalized_batch(random_model, [(x1, x2[:-1])], th)
    with pytest.raises(ValueError, match="unknown estimator backend"):
        estimate_normalized(random_model, x1, x2, th, refine="NOPE")
    with pytest.raises(ValueError, match="candidates must be"):
        estimate_normalized(random_model, x1, x2, th, candidates="some")


def test_device_must_be_the_models(random_model):
    _, x1, x2, th, _ = normalized_pair(15)
    with pytest.raises(ValueError, match="the model is on cpu"):
        estimate_normalized(random_model, x1, x2, th, device="meta")


class _NoForward(torch.nn.Module):
    """A model whose forward must not run (the clean-input shortcut skips it)."""

    def __init__(self, model):
        super().__init__()
        self.inner, self.config, self.calls = model, model.config, 0

    def forward(self, x):
        self.calls += 1
        return self.inner(x)


@pytest.mark.parametrize("ratio, expect_skip", [(0.95, True), (0.5, False)])
def test_clean_shortcut_skips_the_network_only_on_clean_input(random_model, ratio,
                                                                expect_skip):
    p, x1, x2, th, f = normalized_pair(3, n=300, inlier_ratio=ratio)
    model = _NoForward(random_model)
    config = PipelineConfig(clean_inlier_ratio=0.8)
    r = estimate_normalized(model, x1, x2, th, focal=f, config=config)
    assert (model.calls == 0) == expect_skip
    if expect_skip:
        assert r.backend == "POSELIB" and r.selection["kept"] == "plain"
        assert "clean input" in r.selection["reason"] and r.timings["network"] == 0.0
        assert r.inliers.mean() >= 0.8 and len(r.kept) == 0
        assert rotation_error_deg(r.R, p.R) < 1.0
        np.testing.assert_array_equal(r.inliers, verify(r.E, x1, x2, th))
    else:
        assert r.backend == "BCLNET+POSELIB"


def test_clean_shortcut_is_on_by_default_at_0_6_and_off_for_other_estimators(random_model):
    p, x1, x2, th, f = normalized_pair(3, n=300, inlier_ratio=0.95)
    model = _NoForward(random_model)
    r = estimate_normalized(model, x1, x2, th, focal=f, refine="POSELIB")
    assert model.calls == 0 and PipelineConfig().clean_inlier_ratio == 0.6
    assert ">= 0.6" in r.selection["reason"]
    for config, refine in ((PipelineConfig(clean_inlier_ratio=None), "POSELIB"),
                           (PipelineConfig(), "USAC_MAGSAC"),
                           (PipelineConfig(), None)):
        model = _NoForward(random_model)
        estimate_normalized(model, x1, x2, th, focal=f, refine=refine, config=config)
        assert model.calls == 1


@pytest.mark.parametrize("bad", [{"clean_inlier_ratio": 0.0}, {"clean_inlier_ratio": 1.5},
                                 {"clean_inlier_ratio": True}, {"clean_min_iters": 0}])
def test_clean_shortcut_settings_are_checked(bad):
    with pytest.raises(ValueError, match="clean_"):
        PipelineConfig(**bad)


def test_network_subset_is_even_increasing_and_deterministic():
    from bclfilter.pipeline.core import network_subset
    sub = network_subset(2000, 1000)
    np.testing.assert_array_equal(sub, np.arange(0, 2000, 2))
    sub = network_subset(1001, 500)
    assert len(sub) == 500 and len(np.unique(sub)) == 500
    assert sub[0] == 0 and sub[-1] >= 1001 - 1001 / 500 - 1 and sub.max() < 1001
    assert np.all(np.diff(sub) >= 1) and np.all(np.diff(sub) <= 3)


@pytest.mark.parametrize("refine", [None, "POSELIB"])
def test_network_max_points_runs_the_network_on_the_subset_and_ranks_every_point(
        refine, monkeypatch):
    """Above ``network_max_points`` the network sees exactly the subset; every point is scored
    under the subset's E (the first solve for an estimator's ranking), the kept indices refer
    to the input, and ``network_points`` reports the subset's size."""
    from bclfilter.geometry import symmetric_epipolar_distance, weighted_eight_point
    from bclfilter.model import BCLNet, BCLNetConfig
    from bclfilter.pipeline.core import network_subset
    torch.manual_seed(0)   # with re-solves, so that the first solve and E_hat differ
    random_model = BCLNet(BCLNetConfig(channels=16, clusters=8, irls_steps=3,
                                       eight_point="conditioned")).eval()
    p, x1, x2, th, f = normalized_pair(5, n=300)
    seen = []
    forward = type(random_model).forward

    def spy(self, x):
        seen.append(x.shape)
        out = forward(self, x)
        seen.append(out)
        return out
    monkeypatch.setattr(type(random_model), "forward", spy)
    cfg = PipelineConfig(network_max_points=128, clean_inlier_ratio=None)
    r = estimate_normalized(random_model, x1, x2, th, refine=refine, focal=f, config=cfg)
    assert seen[0] == (1, 128, 4)
    out, sub = seen[1], network_subset(300, 128)
    assert r.network_points == 128 and r.probabilities.shape == (300,)
    np.testing.assert_array_equal(r.kept, sub[out.kept[1][0].numpy()])
    x = torch.from_numpy(np.concatenate([x1, x2], axis=1))
    if refine is None:
        e = out.E_hat.double()
    else:
        xs = x[sub][out.kept[1][0]].unsqueeze(0)
        e = weighted_eight_point(xs, out.eight_point_weights.double(),
                                 conditioned=random_model.config.eight_point == "conditioned")
    d = symmetric_epipolar_distance(x.unsqueeze(0), e)[0].numpy()
    tn = random_model.config.inlier_threshold
    np.testing.assert_allclose(r.probabilities, tn / (tn + d), rtol=1e-3, atol=1e-7)  # f32 solve
    other = out.E_hat.double() if refine is not None else None
    if other is not None:   # the test tells the two solves apart
        d_hat = symmetric_epipolar_distance(x.unsqueeze(0), other)[0].numpy()
        assert not np.allclose(r.probabilities, tn / (tn + d_hat), rtol=1e-2)
    # the subset's own scores are the network's (up to its float32)
    net = (out.scores if refine is None else out.guide_scores)[0].double().numpy()
    np.testing.assert_allclose(r.probabilities[sub], net, rtol=2e-3, atol=1e-6)
    # at or above N the network sees everything, as without the setting
    seen.clear()
    r = estimate_normalized(random_model, x1, x2, th, refine=refine, focal=f,
                            config=cfg.replace(network_max_points=300))
    assert seen[0] == (1, 300, 4) and r.network_points is None


@pytest.mark.parametrize("bad", [63, 0, 1.5, True, "1000"])
def test_network_max_points_is_checked(bad):
    with pytest.raises(ValueError, match="network_max_points"):
        PipelineConfig(network_max_points=bad)


def test_guided_min_iters_sets_poselibs_minimum_behind_the_network_only(monkeypatch):
    """The guided PoseLib run gets ``guided_min_iters`` as its minimum (PoseLib's 1000 by
    default); the clean-input shortcut's run before it keeps its own minimum."""
    from bclfilter.robust import import_poselib
    poselib = import_poselib()
    real, seen = poselib.estimate_relative_pose, []

    def spy(x1, x2, c1, c2, opts, bundle):
        pose, info = real(x1, x2, c1, c2, opts, bundle)
        seen.append((len(x1), opts["min_iterations"], info["iterations"]))
        return pose, info

    monkeypatch.setattr(poselib, "estimate_relative_pose", spy)
    p, x1, x2, th, f = normalized_pair(2, n=800, inlier_ratio=0.4, threshold_px=1.0)
    runs = {}
    for g in (None, 20):
        seen.clear()
        cfg = PipelineConfig(guided_min_iters=g)     # 40 % inliers: the shortcut does not fire
        r = estimate_normalized(oracle_net(p), x1, x2, th, focal=f, config=cfg)
        assert r.fallback is None and r.backend == "BCLNET+POSELIB"
        assert rotation_error_deg(r.R, p.R) < 1.0
        assert len(seen) == 2 and seen[0][0] == len(x1)        # shortcut on all, then guided
        assert seen[0][1] == cfg.clean_min_iters
        runs[g] = seen[1]
    assert runs[None][1] == 1000 and runs[None][2] >= 1000
    assert runs[20][1] == 20 and runs[20][2] < 1000     # the dynamic stop ends it early


@pytest.mark.parametrize("bad", [0, 1.5, True, "100"])
def test_guided_min_iters_is_checked(bad):
    with pytest.raises(ValueError, match="guided_min_iters"):
        PipelineConfig(guided_min_iters=bad)
