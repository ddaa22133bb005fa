"""find_essential_bcl, filter_matches and BCLFilter: the OpenCV overloads, the mask and info,
method semantics, fallbacks and their warnings, batches."""

import warnings

import cv2
import numpy as np
import pytest
import torch

import bclfilter
from bclfilter.api import checks
from bclfilter.api import core as api
from bclfilter.api.core import BCLFilter, BCLFilterWarning
from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.pipeline import verify
from tests.helpers import (
    K0,
    fixed_pose_scene,
    generated_pair,
    one_camera_pair,
    oracle_net,
    score_net,
    with_distractors,
)

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def model(random_model):
    return random_model


@pytest.fixture(scope="module")
def scene():
    """A generated pair seen by one camera with fx == fy (so the focal/pp overload applies),
    pixel coordinates on a 1/8 px grid (exact in float32)."""
    return one_camera_pair()


def _same(a, b):
    (Ea, ma), (Eb, mb) = a[:2], b[:2]
    np.testing.assert_allclose(Ea, Eb, atol=1e-9)
    np.testing.assert_array_equal(ma, mb)


# ---------------------------------------------------------------------------------- overloads


def test_return_types_and_recover_pose(scene, model):
    E, mask = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], model=model)
    assert isinstance(E, np.ndarray) and E.dtype == np.float64 and E.shape == (3, 3)
    assert mask.dtype == np.uint8 and mask.shape == (len(scene["p1"]), 1)
    assert set(np.unique(mask)) <= {0, 1} and mask.sum() >= 5
    n_good, R, t, _ = cv2.recoverPose(E, scene["p1"], scene["p2"], cameraMatrix=scene["K"],
                                      mask=mask.copy())
    assert n_good > 0 and np.allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_the_four_overloads_agree(scene, model):
    p1, p2, K = scene["p1"], scene["p2"], scene["K"]
    ref = bclfilter.find_essential_bcl(p1, p2, K, cv2.USAC_MAGSAC, 0.999, 1.0, 1000,
                                       model=model, return_info=True)
    assert ref[2]["overload"] == "camera" and ref[2]["fallback"] is None
    forms = [
        ((p1, p2), dict(cameraMatrix=K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=1.0)),
        ((p1, p2, scene["f"], scene["pp"], cv2.USAC_MAGSAC, 0.999, 1.0, 1000), {}),
        ((p1, p2), dict(focal=scene["f"], pp=scene["pp"], threshold=1.0,
                        method=cv2.USAC_MAGSAC)),
        ((p1, p2, K, None, K, None, cv2.USAC_MAGSAC, 0.999, 1.0), {}),
        ((p1, p2, K, np.zeros(5), K, np.zeros((1, 5)), cv2.USAC_MAGSAC), {}),
        ((p1, p2, K), dict(cameraMatrix2=K, method=cv2.USAC_MAGSAC)),
    ]
    for args, kw in forms:
        _same(ref, bclfilter.find_essential_bcl(*args, model=model, **kw))
    params = cv2.UsacParams()
    params.threshold, params.confidence, params.maxIterations = 1.0, 0.999, 1000
    out = bclfilter.find_essential_bcl(p1, p2, K, K, None, None, params, refine="magsac",
                                       model=model, return_info=True)
    assert out[2]["overload"] == "usac_params"
    _same(ref, out)


@pytest.mark.parametrize("sampler", ["SAMPLING_UNIFORM", "SAMPLING_PROSAC"])
def test_usac_params_refinement_runs_opencv_usac(scene, model, sampler):
    params = cv2.UsacParams()
    params.threshold, params.sampler = 1.0, getattr(cv2, sampler)
    E, mask, info = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"],
                                                 scene["K"], None, None, params, model=model,
                                                 return_info=True)
    assert info["backend"] == "BCLNET+USAC_PARAMS" and info["fallback"] is None
    assert E.shape == (3, 3) and mask.shape == (len(scene["p1"]), 1)
    x1 = checks.normalize_pixels(scene["p1"], scene["K"], None)
    x2 = checks.normalize_pixels(scene["p2"], scene["K"], None)
    np.testing.assert_array_equal(mask.ravel() > 0, verify(E, x1, x2, 1.0 / scene["f"]))


@pytest.mark.parametrize("layout", ["n2_f64", "n12_f32", "1n2_f32", "list", "tensor"])
def test_point_layouts(scene, model, layout):
    p1, p2, K = scene["p1"], scene["p2"], scene["K"]
    ref = bclfilter.find_essential_bcl(p1, p2, K, model=model)
    conv = {"n2_f64": lambda a: a, "n12_f32": lambda a: a.astype(np.float32).reshape(-1, 1, 2),
            "1n2_f32": lambda a: a.astype(np.float32)[None], "list": lambda a: a.tolist(),
            "tensor": lambda a: torch.from_numpy(a)}[layout]
    _same(ref, bclfilter.find_essential_bcl(conv(p1), conv(p2), K, model=model))


def test_mask_argument_is_filled_in_place(scene, model):
    out = np.full((len(scene["p1"]), 1), 7, np.uint8)
    E, mask = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], mask=out,
                                           model=model)
    assert mask is out and set(np.unique(out)) <= {0, 1}
    with pytest.raises(ValueError, match="mask must have N = 240 elements"):
        bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"],
                                     mask=np.zeros(3, np.uint8), model=model)


def test_mask_is_the_threshold_rule_over_all_points(scene, model):
    for thr in (0.5, 2.0):
        E, mask, info = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"],
                                                     threshold=thr, model=model,
                                                     return_info=True)
        x1 = checks.normalize_pixels(scene["p1"], scene["K"], None)
        x2 = checks.normalize_pixels(scene["p2"], scene["K"], None)
        assert info["threshold_normalized"] == pytest.approx(thr / scene["f"])
        np.testing.assert_array_equal(mask.ravel() > 0, verify(E, x1, x2, thr / scene["f"]))


def test_info_dict(scene, model):
    E, mask, info = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"],
                                                 model=model, return_info=True)
    n = len(scene["p1"])
    assert info["probabilities"].shape == (n,)
    assert info["kept"].shape == (model.config.kept_sizes(n)[1],)
    assert info["num_inliers"] == int(mask.sum())
    assert info["backend"] == "BCLNET+POSELIB" and info["fallback"] is None
    assert info["R"].shape == (3, 3) and info["t"].shape == (3,)
    assert {"network", "refine", "verify", "total"} <= set(info["timings"])
    assert info["weights"] == "given model"


@pytest.mark.parametrize("method,refine,backend", [
    (cv2.RANSAC, "method", "BCLNET+RANSAC"), (cv2.USAC_PROSAC, "method", "BCLNET+USAC_PROSAC"),
    (None, "prosac", "BCLNET+USAC_PROSAC"), (None, "RANSAC", "BCLNET+RANSAC"),
    (cv2.USAC_ACCURATE, "method", "BCLNET+USAC_ACCURATE")])
def test_method_selects_the_refinement(scene, model, method, refine, backend):
    args = (scene["p1"], scene["p2"], scene["K"]) + (() if method is None else (method,))
    *_, info = bclfilter.find_essential_bcl(*args, refine=refine, model=model,
                                            return_info=True)
    assert info["backend"] == backend


def test_network_only_and_conflicts(scene, model):
    *_, info = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], refine=None,
                                            model=model, return_info=True)
    # random weights: the network-only estimate is degenerate here and falls back, reasoned
    assert info["backend"] == "BCLNET" or info["fallback"].startswith("degenerate BCLNET")
    with pytest.raises(ValueError, match="disagree"):
        bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], cv2.RANSAC,
                                     refine="prosac", model=model)


def test_distortion_is_undone(scene, model):
    K, p1, p2 = scene["K"], scene["p1"], scene["p2"]
    d1 = np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])
    d2 = np.array([0.08, -0.02, 0.0, 0.0, 0.0])

    def distort(p, d):
        rays = np.concatenate([checks.normalize_pixels(p, K, None), np.ones((len(p), 1))], axis=1)
        return cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, d)[0].reshape(-1, 2)

    q1, q2 = distort(p1, d1), distort(p2, d2)
    assert np.abs(q1 - p1).max() > 5  # the distortion is not negligible
    ref, ref_mask, ref_info = bclfilter.find_essential_bcl(p1, p2, K, model=model,
                                                           return_info=True)
    E, mask, info = bclfilter.find_essential_bcl(q1, q2, K, d1, K, d2, model=model,
                                                 return_info=True)
    assert info["overload"] == "distortion"
    # undistortPoints is iterative (residual ~1e-4 px here) and the float32 network amplifies
    # that a little: the results agree closely, not bit for bit
    assert min(np.abs(E - ref).max(), np.abs(E + ref).max()) < 1e-3
    assert (mask == ref_mask).mean() > 0.99
    assert np.median(np.abs(info["probabilities"] - ref_info["probabilities"])) < 1e-4
    # ignoring the distortion gives a different answer
    E_raw, _ = bclfilter.find_essential_bcl(q1, q2, K, model=model)
    assert min(np.abs(E_raw - ref).max(), np.abs(E_raw + ref).max()) > 1e-2


def test_two_cameras_threshold_uses_the_mean_focal(scene, model):
    K2 = scene["K"].copy()
    K2[0, 0] = K2[1, 1] = 1100.0
    p2 = np.concatenate([checks.normalize_pixels(scene["p2"], scene["K"], None),
                         np.ones((len(scene["p2"]), 1))], axis=1) @ K2.T
    *_, info = bclfilter.find_essential_bcl(scene["p1"], p2[:, :2], scene["K"],
                                            cameraMatrix2=K2, threshold=2.0, model=model,
                                            return_info=True)
    assert info["focal_mean"] == pytest.approx((700 + 700 + 1100 + 1100) / 4)
    assert info["threshold_normalized"] == pytest.approx(2.0 / 900)


# ---------------------------------------------------------------------------------- fallback


def test_no_weights_falls_back_with_a_warning(scene, monkeypatch, tmp_path):
    monkeypatch.delenv("BCLFILTER_WEIGHTS", raising=False)
    monkeypatch.setattr(bclfilter.weights, "DEFAULT_WEIGHTS", tmp_path / "missing.pt")
    monkeypatch.setattr(api, "_DEFAULT_FILTERS", {})
    with pytest.warns(BCLFilterWarning, match="no trained BCLNet weights"):
        E, mask, info = bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"],
                                                     return_info=True)
    assert info["backend"] == "POSELIB"
    assert "missing.pt" in info["fallback"] and "PoseLib" in info["fallback"]
    assert info["kept"].size == 0 and E.shape == (3, 3)
    assert mask[scene["gt"]].mean() > 0.5 and mask[~scene["gt"]].mean() < 0.1


def test_few_points_fall_back_below_the_network_minimum(scene, model):
    with pytest.warns(BCLFilterWarning, match="fallback to POSELIB"):
        *_, info = bclfilter.find_essential_bcl(scene["p1"][:12], scene["p2"][:12], scene["K"],
                                                model=model, return_info=True)
    assert info["fallback"].startswith("too few correspondences for BCLNet: N=12 < 32")
    # the fallback runs the method the user named
    with pytest.warns(BCLFilterWarning, match="fallback to RANSAC"):
        *_, info = bclfilter.find_essential_bcl(scene["p1"][:12], scene["p2"][:12], scene["K"],
                                                cv2.RANSAC, model=model, return_info=True)
    assert info["backend"] == "RANSAC"


def test_no_model_found_at_all_warns_and_returns_none(model):
    p = np.tile([[100.0, 200.0]], (40, 1))  # one point repeated: no geometry at all
    with pytest.warns(BCLFilterWarning, match="no essential matrix found"):
        E, mask, info = bclfilter.find_essential_bcl(p, p.copy(), K0, model=model,
                                                     return_info=True)
    assert E is None and mask.shape == (40, 1) and mask.dtype == np.uint8 and mask.sum() == 0
    assert "the fallback failed too" in info["fallback"]


def test_bclfilter_refuses_a_training_model_and_other_modules():
    torch.manual_seed(0)
    with pytest.raises(ValueError, match="training mode"):
        BCLFilter(BCLNet(BCLNetConfig()).train())
    with pytest.raises(TypeError, match="must be a bclfilter BCLNet"):
        BCLFilter(torch.nn.Linear(2, 2))


# ---------------------------------------------------------------------------------- filter_matches


@pytest.fixture(scope="module")
def keypoints(scene):
    """Keypoints with distractors, shuffled in image 2, and the true index pairs."""
    return with_distractors(scene["p1"], scene["p2"], seed=3, extra1=30, extra2=20)


def test_filter_matches_keeps_the_types(scene, model, keypoints):
    kp1, kp2, pairs = keypoints
    K = scene["K"]
    ref_E, ref_mask = bclfilter.find_essential_bcl(kp1[pairs[:, 0]], kp2[pairs[:, 1]], K,
                                                   model=model)
    keep = ref_mask.ravel() > 0
    # (M, 2) index arrays, int64 and int32
    for dt in (np.int64, np.int32):
        kept, info = bclfilter.filter_matches(kp1, kp2, pairs.astype(dt), K, K, model=model,
                                              return_info=True)
        assert isinstance(kept, np.ndarray) and kept.dtype == dt
        np.testing.assert_array_equal(kept, pairs[keep])
        np.testing.assert_array_equal(info["mask"], keep)
        np.testing.assert_allclose(info["E"], ref_E, atol=1e-9)
    # cv2.KeyPoint + cv2.DMatch lists
    k1 = [cv2.KeyPoint(float(x), float(y), 3.0) for x, y in kp1]
    k2 = [cv2.KeyPoint(float(x), float(y), 3.0) for x, y in kp2]
    dm = [cv2.DMatch(int(a), int(b), 0.5) for a, b in pairs]
    kept = bclfilter.filter_matches(k1, k2, dm, K, K, model=model)
    assert isinstance(kept, list) and all(isinstance(m, cv2.DMatch) for m in kept)
    assert [m for m, k in zip(dm, keep) if k] == kept  # the same objects, in order
    # knnMatch lists of lists (first of each is used; empty lists dropped)
    knn = [[m, cv2.DMatch(m.queryIdx, 0, 9.0)] for m in dm]
    knn.insert(5, [])
    kept = bclfilter.filter_matches(kp1, k2, knn, K, model=model)
    assert isinstance(kept, list) and all(isinstance(m, list) for m in kept)
    assert [m[0] for m in kept] == [m for m, k in zip(dm, keep) if k]


def test_filter_matches_small_inputs_are_empty_results(scene, model, keypoints):
    kp1, kp2, pairs = keypoints
    for m in (np.zeros((0, 2), np.int64), pairs[:3]):
        kept, info = bclfilter.filter_matches(kp1, kp2, m, scene["K"], model=model,
                                              return_info=True)
        assert kept.shape == (0, 2) and kept.dtype == np.int64
        assert info["fallback"].startswith(f"fewer than 5 matches ({len(m)})")
    kept = bclfilter.filter_matches(kp1, kp2, [], scene["K"], model=model)
    assert kept == []


def test_filter_matches_bad_input(scene, model, keypoints):
    kp1, kp2, pairs = keypoints
    K = scene["K"]
    bad = pairs.copy()
    bad[7, 1] = len(kp2)
    with pytest.raises(ValueError, match=rf"match 7 indexes kp2 \(trainIdx\) at {len(kp2)}, "
                                         rf"outside \[0, {len(kp2)}\)"):
        bclfilter.filter_matches(kp1, kp2, bad, K, model=model)
    with pytest.raises(ValueError, match="indexes kp1"):
        bclfilter.filter_matches(kp1, kp2, pairs - 1, K, model=model)
    with pytest.raises(TypeError, match="must be integers, got dtype float64"):
        bclfilter.filter_matches(kp1, kp2, pairs.astype(float), K, model=model)
    with pytest.raises(ValueError, match=r"shape \(M, 2\), got \(10, 3\)"):
        bclfilter.filter_matches(kp1, kp2, np.zeros((10, 3), int), K, model=model)
    with pytest.raises(TypeError, match="matches\\[1\\] is int"):
        bclfilter.filter_matches(kp1, kp2, [cv2.DMatch(0, 0, 1.0), 3], K, model=model)
    with pytest.raises(TypeError, match="got dict"):
        bclfilter.filter_matches(kp1, kp2, {}, K, model=model)
    with pytest.raises(TypeError, match="mixes cv2.KeyPoint"):
        bclfilter.filter_matches([cv2.KeyPoint(1, 1, 1), (2, 2)], kp2, pairs[:1], K,
                                 model=model)
    with pytest.raises(ValueError, match="singular"):
        bclfilter.filter_matches(kp1, kp2, pairs, K, np.ones((3, 3)), model=model)


# ---------------------------------------------------------------------------------- BCLFilter


def test_batch_equals_per_pair_and_runs_one_forward_per_n(scene, keypoints):
    """find_essential_batch / filter_matches_batch give each pair's own answer (float64: no
    batched-kernel rounding), the network running once per group of equal N and not at all
    below its minimum."""
    torch.manual_seed(2)
    filt = BCLFilter(BCLNet(BCLNetConfig()).eval().double())
    calls = []
    filt.model.register_forward_hook(lambda m, i, o: calls.append(tuple(i[0].shape)))
    p1, p2, K = scene["p1"], scene["p2"], scene["K"]
    pairs = [(p1, p2, K), (p1[:150], p2[:150], K, K), (p1[40:], p2[40:], K),
             (p1[-150:], p2[-150:], K), (p1[:9], p2[:9], K)]
    batch = filt.find_essential_batch(pairs, return_info=True)
    assert sorted(calls) == [(1, 200, 4), (1, 240, 4), (2, 150, 4)]  # N = 9 skips it
    for pair, (E, mask, info) in zip(pairs, batch):
        E1, mask1, info1 = filt(*pair, return_info=True)
        np.testing.assert_allclose(E, E1, atol=1e-9)
        np.testing.assert_array_equal(mask, mask1)
        assert info["backend"] == info1["backend"] and info["fallback"] == info1["fallback"]
        np.testing.assert_array_equal(info["kept"], info1["kept"])
        np.testing.assert_allclose(info["probabilities"], info1["probabilities"], atol=1e-9)
    assert batch[-1][2]["fallback"].startswith("too few correspondences")
    kp1, kp2, idx = keypoints
    items = [(kp1, kp2, idx, K), (kp1, kp2, idx[::2], K, K)]
    for item, got in zip(items, filt.filter_matches_batch(items)):
        np.testing.assert_array_equal(got, filt.filter_matches(*item))


def test_bclfilter_repr_and_attributes(model):
    filt = BCLFilter(model)
    assert filt.model is model and filt.device == torch.device("cpu")
    assert "given model" in repr(filt)


def test_warning_points_at_the_caller(scene, monkeypatch, tmp_path):
    monkeypatch.delenv("BCLFILTER_WEIGHTS", raising=False)
    monkeypatch.setattr(bclfilter.weights, "DEFAULT_WEIGHTS", tmp_path / "missing.pt")
    monkeypatch.setattr(api, "_DEFAULT_FILTERS", {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bclfilter.filter_matches(scene["p1"], scene["p2"], np.tile(np.arange(240), (2, 1)).T,
                                 scene["K"])
    assert caught and caught[0].filename == __file__


# ---------------------------------------------------------------------------------- intrinsics


def test_intrinsics_from_image_size():
    K = bclfilter.intrinsics_from_image_size(640, 480)
    np.testing.assert_allclose(K, [[768, 0, 319.5], [0, 768, 239.5], [0, 0, 1]])
    K = bclfilter.intrinsics_from_image_size(1000, 800, fov_deg=90)
    assert K[0, 0] == pytest.approx(500.0) and K[1, 1] == pytest.approx(500.0)
    with pytest.raises(ValueError, match="width must be positive"):
        bclfilter.intrinsics_from_image_size(0, 480)
    with pytest.raises(ValueError, match=r"fov_deg must lie in \(0, 180\)"):
        bclfilter.intrinsics_from_image_size(640, 480, fov_deg=200)


def test_default_device_is_auto(monkeypatch):
    """BCLFilter loads its model onto resolve_device('auto') unless told otherwise."""
    seen = []
    real = api.load_model

    def spy(path=None, *, device=None, **kw):
        seen.append(device)
        return real(path, device=device, **kw)

    monkeypatch.setattr(api, "load_model", spy)
    f = api.BCLFilter()
    assert seen == ["auto"]
    assert f.device == api.resolve_device("auto")


# ----------------------------------------------------- method semantics, fallbacks, repeats


def test_naming_a_method_runs_that_estimator_behind_the_network():
    p = generated_pair(7, n_points=200, inlier_ratio=0.5, noise_px=0.5)
    filt = BCLFilter(model=oracle_net(p))
    # not naming a method: the default (PoseLib); naming one: that estimator
    *_, info = filt.find_essential(p.kp1, p.kp2, p.K1, p.K2, return_info=True)
    assert info["backend"] == "BCLNET+POSELIB" and info["R"] is not None
    for flag, name in ((cv2.RANSAC, "RANSAC"), (cv2.USAC_MAGSAC, "USAC_MAGSAC"),
                       (cv2.USAC_PARALLEL, "USAC_PARALLEL"), (cv2.LMEDS, "LMEDS")):
        *_, info = filt.find_essential(p.kp1, p.kp2, p.K1, p.K2, method=flag,
                                       return_info=True)
        assert info["backend"] == f"BCLNET+{name}", name
        assert info["fallback"] is None


def test_every_fallback_warns_and_runs_the_named_method():
    p = generated_pair(7, n_points=200, inlier_ratio=0.5, noise_px=0.5)
    filt = BCLFilter(model=oracle_net(p))
    with pytest.warns(BCLFilterWarning, match="fallback to USAC_MAGSAC"):
        *_, info = filt.find_essential(p.kp1[:20], p.kp2[:20], p.K1, p.K2,
                                       method=cv2.USAC_MAGSAC, return_info=True)
    assert info["backend"] == "USAC_MAGSAC" and "N=20 < 32" in info["fallback"]
    with pytest.warns(BCLFilterWarning, match="fallback to POSELIB"):
        *_, info = filt.find_essential(p.kp1[:20], p.kp2[:20], p.K1, p.K2, return_info=True)
    # a degenerate network result (network-only path) warns too
    bad = score_net(lambda x: np.full(len(x), 0.5))
    with pytest.warns(BCLFilterWarning, match="degenerate"):
        BCLFilter(model=bad).find_essential(p.kp1, p.kp2, p.K1, p.K2, refine=None)
    # no warning when nothing fell back
    with warnings.catch_warnings():
        warnings.simplefilter("error", BCLFilterWarning)
        filt.find_essential(p.kp1, p.kp2, p.K1, p.K2)


@pytest.mark.parametrize("refine", ["magsac", "ransac", "lmeds", "prosac", "poselib", None])
def test_repeated_calls_are_identical_for_a_thread_count(shipped_model, refine):
    p1, p2, *_ = fixed_pose_scene(seed=5, outliers=0.5)
    runs = [bclfilter.find_essential_bcl(p1, p2, K0, model=shipped_model, refine=refine)
            for _ in range(3)]
    for E, mask in runs[1:]:
        np.testing.assert_array_equal(E, runs[0][0])
        np.testing.assert_array_equal(mask, runs[0][1])


# ---------------------------------------------------------------------------------- scores


def test_match_scores_make_poselib_sample_all_points_in_the_blended_order(model):
    big = one_camera_pair(seed=5, n=2000, inlier_ratio=0.3)
    scores = big["gt"] + np.random.default_rng(0).uniform(0, 0.8, 2000)  # informative
    _, _, plain = bclfilter.find_essential_bcl(big["p1"], big["p2"], big["K"], model=model,
                                               return_info=True)
    E, mask, info = bclfilter.find_essential_bcl(big["p1"], big["p2"], big["K"], model=model,
                                                 scores=scores, return_info=True)
    assert len(plain["candidates"]) < 2000 and len(info["candidates"]) == 2000
    assert info["backend"] == "BCLNET+POSELIB"
    assert (mask[:, 0] == 1)[big["gt"]].mean() > 0.9          # the true inliers are found
    # the same through the filter object and its batch call
    f = BCLFilter(model)
    E2, _ = f.find_essential(big["p1"], big["p2"], big["K"], scores=scores)
    (E3, _), = f.find_essential_batch([(big["p1"], big["p2"], big["K"])], scores=[scores])
    np.testing.assert_allclose(E2, E, atol=1e-9)
    np.testing.assert_allclose(E3, E, atol=1e-9)


def test_bad_match_scores_are_refused(scene, model):
    n = len(scene["p1"])
    with pytest.raises(ValueError, match=rf"scores must have one confidence.*\({n},\)"):
        bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], model=model,
                                     scores=np.ones(n - 1))
    bad = np.ones(n)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="scores must be finite"):
        bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], model=model,
                                     scores=bad)
    with pytest.raises(ValueError, match="one .* per pair"):
        BCLFilter(model).find_essential_batch([(scene["p1"], scene["p2"], scene["K"])],
                                              scores=np.ones(n))
    with pytest.raises(TypeError, match="scores"):
        bclfilter.find_essential_bcl(scene["p1"], scene["p2"], scene["K"], model=model,
                                     scores="high")
