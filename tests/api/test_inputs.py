"""bclfilter.api.inputs: matcher outputs through filter_matches (LightGlue / hloc dicts,
kornia LAFs, tensors, cv2 types), each input style round-tripping its type; distortion."""

import cv2
import numpy as np
import pytest
import torch

import bclfilter
from bclfilter.api.inputs import laf_centers, matched_keypoints, split_matcher_output
from tests.helpers import generated_pair, with_distractors


@pytest.fixture(scope="module")
def model(shipped_model):
    return shipped_model


@pytest.fixture(scope="module")
def scene():
    """A pair with 40 extra unmatched keypoints in image 0 and shuffled keypoints in image 1:
    (kp0 (N0, 2), kp1 (N1, 2), matches0 (N0,) with -1, K1, K2)."""
    p = generated_pair(5, n_points=300, inlier_ratio=0.5)
    kp0, kp1, pairs = with_distractors(p.kp1, p.kp2, seed=0, extra1=40, extra2=0, high=400)
    matches0 = np.full(len(kp0), -1, np.int64)
    matches0[pairs[:, 0]] = pairs[:, 1]  # keypoint i of image 0 <-> its partner
    # float32-exact coordinates, so that cv2.KeyPoint (float32) carries the same points
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731
    return f32(kp0), f32(kp1), matches0, p.K1, p.K2


@pytest.fixture(scope="module")
def reference(scene, model):
    """filter_matches on plain (M, 2) arrays: the mask every other input style must give."""
    kp0, kp1, m0, K1, K2 = scene
    pairs = np.stack([np.flatnonzero(m0 >= 0), m0[m0 >= 0]], 1)
    kept, info = bclfilter.filter_matches(kp0, kp1, pairs, K1, K2, model=model,
                                          return_info=True)
    assert info["fallback"] is None and 20 < len(kept) < len(pairs)
    return pairs, info["mask"]


def test_tensor_matches_come_back_as_tensors(scene, model, reference):
    kp0, kp1, m0, K1, K2 = scene
    pairs, keep = reference
    t = torch.from_numpy(pairs).int()
    kept = bclfilter.filter_matches(torch.from_numpy(kp0), torch.from_numpy(kp1),
                                    t, K1, K2, model=model)
    assert isinstance(kept, torch.Tensor) and kept.dtype == torch.int32
    np.testing.assert_array_equal(kept.numpy(), pairs[keep])
    arr = bclfilter.filter_matches(kp0, kp1, pairs.astype(np.int32), K1, K2, model=model)
    assert isinstance(arr, np.ndarray) and arr.dtype == np.int32


@pytest.mark.parametrize("batched", [False, True])
def test_lightglue_dict_with_matches0_round_trips(scene, model, reference, batched):
    kp0, kp1, m0, K1, K2 = scene
    pairs, keep = reference
    scores = torch.where(torch.from_numpy(m0) >= 0, 0.9, 0.0)
    pred = {"keypoints0": torch.from_numpy(kp0), "keypoints1": torch.from_numpy(kp1),
            "matches0": torch.from_numpy(m0), "matching_scores0": scores, "extra": "kept as is"}
    if batched:
        pred = {k: (v[None] if isinstance(v, torch.Tensor) else v) for k, v in pred.items()}
    out = bclfilter.filter_matches(pred, K1, K2, model=model)
    assert isinstance(out, dict) and set(out) == set(pred) and out["extra"] == "kept as is"
    m_out = out["matches0"]
    assert isinstance(m_out, torch.Tensor) and m_out.shape == pred["matches0"].shape
    m_out = m_out.reshape(-1).numpy()
    expected = np.full_like(m0, -1)
    expected[pairs[keep, 0]] = pairs[keep, 1]
    np.testing.assert_array_equal(m_out, expected)
    s = out["matching_scores0"].reshape(-1)
    assert torch.all((s > 0) == torch.from_numpy(m_out >= 0))
    # keyword form too
    out2 = bclfilter.filter_matches(pred, K1=K1, K2=K2, model=model)
    assert torch.equal(out2["matches0"], out["matches0"])


def test_lightglue_pruned_matches_list_and_hloc_numpy(scene, model, reference):
    kp0, kp1, m0, K1, K2 = scene
    pairs, keep = reference
    sc = torch.rand(len(pairs))
    pred = {"keypoints0": torch.from_numpy(kp0)[None], "keypoints1": torch.from_numpy(kp1)[None],
            "matches": [torch.from_numpy(pairs)], "scores": [sc]}
    out = bclfilter.filter_matches(pred, K1, K2, model=model)
    assert isinstance(out["matches"], list) and torch.equal(out["matches"][0],
                                                            torch.from_numpy(pairs[keep]))
    assert torch.equal(out["scores"][0], sc[torch.from_numpy(keep)])
    # hloc: numpy arrays, matches0 int16, unbatched
    hloc = {"keypoints0": kp0, "keypoints1": kp1, "matches0": m0.astype(np.int16)}
    out = bclfilter.filter_matches(hloc, K1, K2, model=model)
    assert isinstance(out["matches0"], np.ndarray) and out["matches0"].dtype == np.int16
    assert int((out["matches0"] >= 0).sum()) == int(keep.sum())


def test_kornia_lafs_and_index_tensor(scene, model, reference):
    kp0, kp1, m0, K1, K2 = scene
    pairs, keep = reference

    def lafs(kp):  # (1, N, 2, 3): scaled identity frames at the keypoints, as kornia builds
        laf = torch.zeros(1, len(kp), 2, 3, dtype=torch.float64)
        laf[0, :, 0, 0] = laf[0, :, 1, 1] = 3.0
        laf[0, :, :, 2] = torch.from_numpy(kp)
        return laf

    l0 = lafs(kp0)
    assert torch.equal(laf_centers(l0)[0], torch.from_numpy(kp0))
    kept = bclfilter.filter_matches(l0, lafs(kp1), torch.from_numpy(pairs), K1, K2, model=model)
    assert isinstance(kept, torch.Tensor)
    np.testing.assert_array_equal(kept.numpy(), pairs[keep])


def test_cv2_types_round_trip(scene, model, reference):
    kp0, kp1, m0, K1, K2 = scene
    pairs, keep = reference
    k0 = [cv2.KeyPoint(float(x), float(y), 3) for x, y in kp0]
    k1 = [cv2.KeyPoint(float(x), float(y), 3) for x, y in kp1]
    dm = [cv2.DMatch(int(a), int(b), 0.0) for a, b in pairs]
    kept, info = bclfilter.filter_matches(k0, k1, dm, K1, K2, model=model, return_info=True)
    # (cv2.KeyPoint + DMatch input also gets the AdaLAM prior, so its mask may differ from the
    # array call's: the type and identity of what comes back is the point here)
    assert 0 < len(kept) < len(dm) and all(isinstance(m, cv2.DMatch) for m in kept)
    assert kept == [dm[i] for i in np.flatnonzero(info["mask"])]


def test_bad_matcher_outputs_are_refused(scene, model, reference):
    kp0, kp1, m0, K1, K2 = scene
    base = {"keypoints0": kp0, "keypoints1": kp1}
    with pytest.raises(TypeError, match="integer match indices"):
        bclfilter.filter_matches({**base, "matches0": m0.astype(np.float32)}, K1, model=model)
    with pytest.raises(ValueError, match="batch of 2 pairs"):
        bclfilter.filter_matches({"keypoints0": np.stack([kp0, kp0]),
                                  "keypoints1": np.stack([kp1, kp1]),
                                  "matches0": np.stack([m0, m0])}, K1, model=model)
    with pytest.raises(ValueError, match="'matches0'"):
        bclfilter.filter_matches(base, K1, model=model)
    with pytest.raises(ValueError, match="one entry per keypoints0"):
        bclfilter.filter_matches({**base, "matches0": m0[:-1]}, K1, model=model)
    with pytest.raises(ValueError, match="outside"):
        bad = m0.copy()
        bad[0] = len(kp1)
        bclfilter.filter_matches({**base, "matches0": bad}, K1, model=model)
    with pytest.raises(TypeError, match="no separate keypoints"):
        bclfilter.filter_matches({**base, "matches0": m0}, kp1, np.zeros((3, 2), int), K1,
                                 model=model)


def test_matched_keypoints_feed_the_torch_api(scene, model, reference):
    kp0, kp1, m0, K1, K2 = scene
    pred = {"keypoints0": torch.from_numpy(kp0)[None], "keypoints1": torch.from_numpy(kp1)[None],
            "matches0": torch.from_numpy(m0)[None]}
    p1, p2, valid = matched_keypoints(pred)
    assert p1.shape == (1, len(kp0), 2) and valid.sum() == (m0 >= 0).sum()
    np.testing.assert_array_equal(p2[0, valid[0]].numpy(), kp1[m0[m0 >= 0]])
    with torch.no_grad():
        out = bclfilter.find_essential_torch(p1, p2, torch.from_numpy(K1),
                                             torch.from_numpy(K2), mask=valid,
                                             refine="magsac", model=model)
    pairs, _ = reference
    _, info = bclfilter.filter_matches(kp0, kp1, pairs, K1, K2, model=model, refine="magsac",
                                       return_info=True)
    np.testing.assert_array_equal(out["inliers"][0, pairs[:, 0]].numpy(), info["mask"])
    _, _, idx, _ = split_matcher_output({k: v[0] for k, v in pred.items()})
    np.testing.assert_array_equal(idx, pairs)


def test_distortion_through_filter_matches(model):
    p = generated_pair(9, n_points=300, inlier_ratio=0.5)
    dist = np.array([-0.25, 0.08, 0.001, -0.001, 0.0])

    def distort(kp, K):  # pixel -> normalized -> distorted pixel (cv2.projectPoints)
        x = cv2.undistortPoints(kp.reshape(-1, 1, 2), K, None).reshape(-1, 2)
        obj = np.c_[x, np.ones(len(x))]
        return cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, dist)[0].reshape(-1, 2)

    d1, d2 = distort(p.kp1, p.K1), distort(p.kp2, p.K2)
    pairs = np.stack([np.arange(300), np.arange(300)], 1)
    kept, info = bclfilter.filter_matches(d1, d2, pairs, p.K1, p.K2, distCoeffs1=dist,
                                          distCoeffs2=dist, model=model, return_info=True)
    E, mask = bclfilter.find_essential_bcl(d1, d2, p.K1, dist, p.K2, dist, model=model)
    np.testing.assert_array_equal(info["mask"], mask[:, 0] > 0)
    _, ignored = bclfilter.filter_matches(d1, d2, pairs, p.K1, p.K2, model=model,
                                          return_info=True)
    assert (ignored["mask"] != info["mask"]).any()  # the coefficients were used, not dropped
