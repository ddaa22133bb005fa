"""bclfilter.api.torch_api.find_essential_torch: batched and padded == per-pair numpy
(float64), gradients, checks."""

import copy
import warnings

import cv2
import numpy as np
import pytest
import torch

import bclfilter
from bclfilter import BCLFilterWarning, find_essential_torch
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
from bclfilter.pipeline.config import DEFAULT_BACKEND


@pytest.fixture(scope="module")
def model64(shipped_model):
    return copy.deepcopy(shipped_model).double()


@pytest.fixture(scope="module")
def pairs():
    # small, clean pairs (ratio-tested style): the API checks below need the network path
    # to succeed on them; at 50 % inliers and 0.3-2 px noise the network-only E of 160 points
    # has fewer than 5 one-pixel inliers on one of three pairs without a min_kept floor and
    # on two with a floor of 384 (measured)
    return generate_pairs(21, 3, SyntheticConfig.from_dict({
        "n_points": 160, "inlier_ratio": 0.8, "noise_px_range": (0.1, 0.3)}))


def _padded(pairs, counts, dtype=torch.float64):
    n = max(counts)
    b = len(pairs)
    k1, k2 = torch.zeros(b, n, 2, dtype=dtype), torch.zeros(b, n, 2, dtype=dtype)
    mask = torch.zeros(b, n, dtype=torch.bool)
    for i, (p, c) in enumerate(zip(pairs, counts)):
        k1[i, :c], k2[i, :c] = torch.from_numpy(p.kp1[:c]), torch.from_numpy(p.kp2[:c])
        mask[i, :c] = True
    K1 = torch.stack([torch.from_numpy(p.K1) for p in pairs]).to(dtype)
    K2 = torch.stack([torch.from_numpy(p.K2) for p in pairs]).to(dtype)
    return k1, k2, K1, K2, mask


@pytest.mark.parametrize("refine", [None, "magsac"])
def test_padded_batch_equals_per_pair_numpy_api(model64, pairs, refine):
    counts = [160, 130, 160]  # two share a count (one forward), one padded
    k1, k2, K1, K2, mask = _padded(pairs, counts)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", BCLFilterWarning)  # a degenerate pair falls back
        out = find_essential_torch(k1, k2, K1, K2, mask=mask, refine=refine, model=model64)
    assert out["E"].shape == (3, 3, 3) and out["inliers"].dtype == torch.bool
    assert out["probabilities"].shape == out["inliers"].shape == (3, 160)
    assert out["fallback"].count(None) >= 2  # the network path ran for most
    for i, (p, c) in enumerate(zip(pairs, counts)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BCLFilterWarning)
            E, m, info = bclfilter.find_essential_bcl(p.kp1[:c], p.kp2[:c], p.K1,
                                                      cameraMatrix2=p.K2, refine=refine,
                                                      model=model64, return_info=True)
        assert out["fallback"][i] == info["fallback"]  # the same fallback, if any
        assert out["backend"][i] == info["backend"]
        Et = out["E"][i].numpy()
        np.testing.assert_allclose(Et * np.sign((Et * E).sum()), E, atol=1e-8)
        np.testing.assert_array_equal(out["inliers"][i, :c].numpy(), m[:, 0] > 0)
        np.testing.assert_allclose(out["probabilities"][i, :c].numpy(), info["probabilities"],
                                   atol=1e-6)
        assert not out["inliers"][i, c:].any() and not out["probabilities"][i, c:].any()
        assert set(out["kept"][i][out["kept"][i] >= 0].tolist()) == set(info["kept"].tolist())
        if out["fallback"][i] is None:  # cheirality on the final inliers
            x1 = cv2.undistortPoints(p.kp1[:c].reshape(-1, 1, 2), p.K1, None)
            x2 = cv2.undistortPoints(p.kp2[:c].reshape(-1, 1, 2), p.K2, None)
            _, R, _, _ = cv2.recoverPose(E, x1, x2, cameraMatrix=np.eye(3), mask=m.copy())
            np.testing.assert_allclose(out["R"][i].numpy(), R, atol=1e-6)


def test_unbatched_input_gives_unbatched_output(model64, pairs):
    p = pairs[0]
    with torch.no_grad():
        out = find_essential_torch(torch.from_numpy(p.kp1), torch.from_numpy(p.kp2),
                                   torch.from_numpy(p.K1), torch.from_numpy(p.K2),
                                   model=model64)
    assert out["E"].shape == (3, 3) and out["inliers"].shape == (160,)
    assert out["E"].dtype == torch.float64
    assert out["fallback"] is None and out["backend"] == "BCLNET"


def test_gradients_reach_the_inputs_and_the_weights(pairs):
    model = bclfilter.load_model()  # float32, parameters require grad
    p = pairs[1]
    kp1 = torch.from_numpy(p.kp1).float().requires_grad_()
    K = torch.from_numpy(p.K1).float().requires_grad_()
    out = find_essential_torch(kp1, torch.from_numpy(p.kp2).float(), K,
                               torch.from_numpy(p.K2).float(), model=model)
    assert out["backend"] == "BCLNET"
    loss = (out["E"] ** 3).sum() + out["probabilities"].sum()
    loss.backward()
    for name, g in (("kpts1", kp1.grad), ("K1", K.grad)):
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0, name
    head = model.pruning_1.head_linear.weight.grad
    assert head is not None and torch.isfinite(head).all() and head.abs().sum() > 0


def test_too_few_valid_points_fall_back_with_a_warning(model64, pairs):
    k1, k2, K1, K2, mask = _padded(pairs[:2], [160, 20])
    with pytest.warns(BCLFilterWarning, match="pair 1: too few correspondences"):
        with torch.no_grad():
            out = find_essential_torch(k1, k2, K1, K2, mask=mask, model=model64)
    assert out["fallback"][0] is None and "N=20 < 32" in out["fallback"][1]
    assert out["backend"][1] == DEFAULT_BACKEND
    assert not out["inliers"][1, 20:].any()
    assert torch.isfinite(out["R"]).all()  # both pairs have a pose


def test_boundary_checks(model64, pairs):
    p = pairs[0]
    t1, t2 = torch.from_numpy(p.kp1), torch.from_numpy(p.kp2)
    K = torch.from_numpy(p.K1)
    with pytest.raises(TypeError, match="torch.Tensor"):
        find_essential_torch(p.kp1, t2, K, model=model64)
    with pytest.raises(ValueError, match=r"\(B, N, 2\) or \(N, 2\)"):
        find_essential_torch(t1[:, :1], t2, K, model=model64)
    with pytest.raises(ValueError, match="same shape"):
        find_essential_torch(t1[:100], t2, K, model=model64)
    with pytest.raises(ValueError, match="one camera or B"):
        find_essential_torch(t1[None].expand(2, -1, -1), t2[None].expand(2, -1, -1),
                             K[None].expand(3, 3, 3), model=model64)
    with pytest.raises(TypeError, match="bool tensor"):
        find_essential_torch(t1, t2, K, mask=torch.ones(160), model=model64)
    with pytest.raises(ValueError, match="mask must have shape"):
        find_essential_torch(t1, t2, K, mask=torch.ones(159, dtype=torch.bool), model=model64)
    with pytest.raises(ValueError, match="refine"):
        find_essential_torch(t1, t2, K, refine="nonsense", model=model64)
    with pytest.raises(ValueError, match="threshold"):
        find_essential_torch(t1, t2, K, threshold=-1.0, model=model64)
    bad = t1.clone()
    bad[3, 0] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        find_essential_torch(bad, t2, K, model=model64)
    with warnings.catch_warnings():  # NaN at a padded (invalid) point is fine
        warnings.simplefilter("error", RuntimeWarning)  # numpy / torch on a NaN
        # (a fallback on this small pair is a property of the weights, reported as a
        # BCLFilterWarning; not what this checks)
        mask = torch.ones(160, dtype=torch.bool)
        mask[3] = False
        with torch.no_grad():
            out = find_essential_torch(bad, t2, K, mask=mask, model=model64)
    assert torch.isfinite(out["E"]).all() and not out["inliers"][3]
