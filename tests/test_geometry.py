"""bclfilter.geometry on seeded synthetic two-view scenes (tests/helpers.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from kornia.geometry.epipolar import essential_from_Rt, symmetrical_epipolar_distance

from bclfilter.geometry import (
    essential_from_pose,
    essential_projection,
    normalize_correspondences,
    normalize_keypoints,
    pose_error_deg,
    recover_pose,
    rotation_error_deg,
    sampson_distance,
    symmetric_epipolar_distance,
    translation_error_deg,
    virtual_correspondences,
    weighted_eight_point,
)
from tests.helpers import normalized_scene, normalized_scene_batch, rotation
from tests.helpers import scene_with_uniform_outliers as two_view_with_outliers

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

K_SIMPLE = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
K_SKEW = np.array([[500.0, 20.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])


def unit(E: torch.Tensor) -> torch.Tensor:
    return E / torch.linalg.norm(E, dim=(-2, -1), keepdim=True)


def sign_free_err(E: torch.Tensor, E_ref: torch.Tensor) -> torch.Tensor:
    """max over the batch of min(|E/|E| - Er/|Er||, |E/|E| + Er/|Er||)."""
    a, b = unit(E), unit(E_ref)
    d = torch.minimum(
        torch.linalg.norm(a - b, dim=(-2, -1)), torch.linalg.norm(a + b, dim=(-2, -1))
    )
    return d.max().item()


def explicit_episym(x: np.ndarray, E: np.ndarray, eps: float = 1e-15) -> np.ndarray:
    """The official formula written out per correspondence (float64 reference)."""
    out = np.empty(x.shape[:2])
    for b in range(x.shape[0]):
        for i in range(x.shape[1]):
            p1 = np.array([x[b, i, 0], x[b, i, 1], 1.0])
            p2 = np.array([x[b, i, 2], x[b, i, 3], 1.0])
            l2 = E[b] @ p1
            l1 = E[b].T @ p2
            r = p2 @ E[b] @ p1
            out[b, i] = r**2 * (
                1 / (l2[0] ** 2 + l2[1] ** 2 + eps) + 1 / (l1[0] ** 2 + l1[1] ** 2 + eps)
            )
    return out


# ----------------------------------------------------------------------------------------------
# normalization
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_normalize_simple_K_by_hand(dtype):
    K = torch.tensor(K_SIMPLE, dtype=dtype)
    kp = torch.tensor([[320.0, 240.0], [820.0, 640.0], [0.0, 0.0]], dtype=dtype)
    # x = (u - 320) / 500, y = (v - 240) / 400
    expected = torch.tensor([[0.0, 0.0], [1.0, 1.0], [-0.64, -0.6]], dtype=dtype)
    out = normalize_keypoints(kp, K)
    assert out.shape == (3, 2) and out.dtype == dtype
    torch.testing.assert_close(out, expected)


def test_normalize_skewed_K_by_hand():
    K = torch.tensor(K_SKEW)
    # y = (v - 240) / 400 = 1; x = (u - 320 - 20 * y) / 500 = (840 - 340) / 500 = 1
    # (kornia's normalize_points_with_intrinsics, which ignores skew, would give x = 1.04)
    kp = torch.tensor([[840.0, 640.0], [340.0, 240.0]])
    out = normalize_keypoints(kp.double(), K)
    torch.testing.assert_close(out, torch.tensor([[1.0, 1.0], [0.04, 0.0]], dtype=torch.float64))
    # round trip K [x y 1]^T == [u v 1]^T
    xh = torch.cat([out, torch.ones(2, 1, dtype=out.dtype)], dim=-1)
    torch.testing.assert_close((xh @ K.T)[:, :2], kp.double())


@pytest.mark.parametrize("B,N", [(1, 8), (3, 50)])
def test_normalize_batched_and_broadcast(B, N):
    g = torch.Generator().manual_seed(0)
    kp = torch.rand(B, N, 2, generator=g, dtype=torch.float64) * 640
    K = torch.tensor(K_SKEW).expand(B, 3, 3).clone()
    K[:, 0, 0] += torch.arange(B, dtype=torch.float64) * 50
    out = normalize_keypoints(kp, K)
    ref = torch.cat([kp, torch.ones(B, N, 1, dtype=kp.dtype)], -1) @ torch.linalg.inv(K).transpose(
        1, 2
    )
    assert out.shape == (B, N, 2)
    torch.testing.assert_close(out, ref[..., :2])
    # one K for the whole batch broadcasts
    torch.testing.assert_close(
        normalize_keypoints(kp, K[0]), normalize_keypoints(kp, K[:1]).expand(B, N, 2)
    )


@pytest.mark.parametrize("device", DEVICES)
def test_normalize_correspondences_different_cameras(device):
    rng = np.random.default_rng(1)
    _, _, x1, x2 = normalized_scene(rng, 30)
    K1 = K_SIMPLE
    K2 = np.array([[800.0, 5.0, 400.0], [0.0, 780.0, 300.0], [0.0, 0.0, 1.0]])
    kp1 = np.concatenate([x1, np.ones((30, 1))], -1) @ K1.T
    kp2 = np.concatenate([x2, np.ones((30, 1))], -1) @ K2.T

    def t(a):
        return torch.as_tensor(a, device=device)

    out = normalize_correspondences(
        t(kp1[:, :2])[None], t(kp2[:, :2])[None], t(K1)[None], t(K2)[None]
    )
    assert out.shape == (1, 30, 4)
    torch.testing.assert_close(out[0].cpu(), torch.as_tensor(np.concatenate([x1, x2], -1)))


def test_singular_K_raises():
    K_bad = torch.tensor([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]])
    kp = torch.zeros(4, 2)
    with pytest.raises(ValueError, match="K is singular"):
        normalize_keypoints(kp, K_bad)
    with pytest.raises(ValueError, match="K is singular"):
        normalize_keypoints(kp, torch.zeros(3, 3))
    with pytest.raises(ValueError, match="K2 is singular"):
        normalize_correspondences(kp, kp, torch.tensor(K_SIMPLE).float(), K_bad)


# ----------------------------------------------------------------------------------------------
# weighted eight-point
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("N", [8, 50, 500])
def test_eight_point_exact_noise_free(B, N):
    R, t, x = normalized_scene_batch(10 + N + B, B, N)
    E = weighted_eight_point(x, torch.ones(B, N, dtype=x.dtype))
    assert E.shape == (B, 3, 3) and E.dtype == torch.float64
    torch.testing.assert_close(torch.linalg.norm(E, dim=(-2, -1)), torch.ones(B, dtype=x.dtype))
    assert sign_free_err(E, essential_from_pose(R, t)) < 1e-5


@pytest.mark.parametrize("device", DEVICES)
def test_eight_point_float32(device):
    R, t, x = normalized_scene_batch(3, 2, 200, dtype=torch.float32, device=device)
    E = weighted_eight_point(x, torch.ones(2, 200, device=device))
    assert E.dtype == torch.float32 and E.device == x.device
    assert sign_free_err(E, essential_from_pose(R, t)) < 1e-2


def test_eight_point_zero_weight_outliers():
    R, t, x = normalized_scene_batch(4, 2, 100)
    g = torch.Generator().manual_seed(4)
    outliers = torch.rand(2, 100, generator=g) < 0.4
    x = x.clone()
    x[..., 2:][outliers] = torch.rand(int(outliers.sum()), 2, generator=g, dtype=x.dtype) - 0.5
    E_gt = essential_from_pose(R, t)
    # the outliers do spoil an unweighted estimate ...
    assert sign_free_err(weighted_eight_point(x, torch.ones(2, 100, dtype=x.dtype)), E_gt) > 1e-2
    # ... and are ignored with zero weight; the positive weights need not be uniform
    w = (~outliers).to(x.dtype) * (0.5 + torch.rand(2, 100, generator=g, dtype=x.dtype))
    assert sign_free_err(weighted_eight_point(x, w), E_gt) < 1e-5


def test_eight_point_is_the_official_formulation():
    """Weights enter M = X^T diag(w) X as given (even negative), design-row order as documented."""
    rng = np.random.default_rng(5)
    _, _, x1, x2 = normalized_scene(rng, 40)
    x = np.concatenate([x1, x2], -1) + rng.normal(scale=1e-2, size=(40, 4))
    w = rng.uniform(-0.2, 1.0, size=40)
    a1, b1, a2, b2 = x.T
    X = np.stack([a2 * a1, a2 * b1, a2, b2 * a1, b2 * b1, b2, a1, b1, np.ones(40)], -1)
    e = np.linalg.eigh(X.T @ (w[:, None] * X))[1][:, 0]
    E_ref = torch.as_tensor((e / np.linalg.norm(e)).reshape(3, 3))[None]
    E = weighted_eight_point(torch.as_tensor(x)[None], torch.as_tensor(w)[None])
    assert sign_free_err(E, E_ref) < 1e-9
    # no weight normalization inside: scaling all weights does not change the result
    E2 = weighted_eight_point(torch.as_tensor(x)[None], 7.0 * torch.as_tensor(w)[None])
    assert sign_free_err(E2, E) < 1e-9


def test_eight_point_matches_opencv():
    _, _, x = normalized_scene_batch(6, 1, 50)
    xn = x[0].numpy()
    E_cv, _ = cv2.findEssentialMat(
        xn[:, :2], xn[:, 2:], np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=1e-6
    )
    cands = torch.as_tensor(E_cv.reshape(-1, 3, 3))  # OpenCV may stack several 3x3 solutions
    E = weighted_eight_point(x, torch.ones(1, 50, dtype=x.dtype))
    errs = [sign_free_err(E, c[None]) for c in cands]
    assert min(errs) < 1e-6


# ----------------------------------------------------------------------------------------------
# epipolar distances
# ----------------------------------------------------------------------------------------------

# E = [t]x with t = (1, 0, 0), R = I: E = [[0, 0, 0], [0, 0, -1], [0, 1, 0]].
# For x1 = (0.3, 0.2), x2 = (0.5, 0.25): E x1 = (0, -1, 0.2), E^T x2 = (0, 1, -0.25),
# x2^T E x1 = -0.25 + 0.2 = -0.05 (x2 is 0.05 off the horizontal epipolar line y = 0.2).
# symmetric: 0.05^2 * (1/1 + 1/1) = 0.005; Sampson: 0.05^2 / (1 + 1) = 0.00125.
E_X = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]])
X_TINY = torch.tensor([[[0.3, 0.2, 0.5, 0.25], [0.3, 0.2, -0.7, 0.2]]])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_symmetric_distance_by_hand(dtype):
    d = symmetric_epipolar_distance(X_TINY.to(dtype), E_X.to(dtype))
    assert d.shape == (1, 2)
    torch.testing.assert_close(d, torch.tensor([[0.005, 0.0]], dtype=dtype))
    s = sampson_distance(X_TINY.to(dtype), E_X.to(dtype))
    torch.testing.assert_close(s, torch.tensor([[0.00125, 0.0]], dtype=dtype))


@pytest.mark.parametrize("B,N", [(1, 8), (3, 50)])
@pytest.mark.parametrize("device", DEVICES)
def test_distances_zero_on_true_correspondences(B, N, device):
    R, t, x = normalized_scene_batch(7, B, N, device=device)
    E = essential_from_pose(R, t)
    d = symmetric_epipolar_distance(x, E)
    s = sampson_distance(x, E)
    assert d.shape == s.shape == (B, N)
    assert d.max().item() < 1e-24 and s.max().item() < 1e-24


def test_symmetric_distance_eps_in_both_denominators():
    # Both epipolar lines degenerate ((E x1)_{0,1} = (E^T x2)_{0,1} = 0) with residual 1:
    # d = 1 * (1 / eps + 1 / eps) = 2e15, where kornia (no eps) returns inf.
    E = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    x = torch.tensor([[[0.1, 0.2, 0.3, 0.4]]])
    for dtype in (torch.float32, torch.float64):
        d = symmetric_epipolar_distance(x.to(dtype), E.to(dtype))
        torch.testing.assert_close(d, torch.tensor([[2e15]], dtype=dtype))
    assert torch.isinf(symmetrical_epipolar_distance(x[..., :2], x[..., 2:], E)).all()
    d = symmetric_epipolar_distance(x.double(), E.double(), eps=1e-3)
    torch.testing.assert_close(d, torch.tensor([[2e3]], dtype=torch.float64))


@pytest.mark.parametrize("B,N", [(1, 8), (3, 50)])
def test_symmetric_distance_matches_formula_and_kornia(B, N):
    g = torch.Generator().manual_seed(8)
    x = torch.rand(B, N, 4, generator=g, dtype=torch.float64) * 2 - 1
    E = torch.randn(B, 3, 3, generator=g, dtype=torch.float64)
    ref = torch.as_tensor(explicit_episym(x.numpy(), E.numpy()))
    torch.testing.assert_close(symmetric_epipolar_distance(x, E), ref, rtol=1e-12, atol=0)
    # float32: agreement to float32 rounding
    torch.testing.assert_close(
        symmetric_epipolar_distance(x.float(), E.float()), ref.float(), rtol=1e-4, atol=1e-6
    )
    # kornia computes the same quantity away from degenerate lines (only the eps differs)
    kd = symmetrical_epipolar_distance(x[..., :2], x[..., 2:], E)
    torch.testing.assert_close(kd, ref, rtol=1e-10, atol=0)


def test_sampson_vs_symmetric():
    # r^2 / (a + b) vs r^2 (1/a + 1/b) >= 4 r^2 / (a + b)
    g = torch.Generator().manual_seed(9)
    x = torch.rand(3, 60, 4, generator=g, dtype=torch.float64) * 2 - 1
    E = torch.randn(3, 3, 3, generator=g, dtype=torch.float64)
    s = sampson_distance(x, E)
    d = symmetric_epipolar_distance(x, E)
    assert (s > 0).all()
    assert (4 * s <= d * (1 + 1e-9)).all()


# ----------------------------------------------------------------------------------------------
# essential from pose, pose errors
# ----------------------------------------------------------------------------------------------


def test_essential_from_pose_forms_and_kornia():
    R, t, x = normalized_scene_batch(11, 3, 20)
    E = essential_from_pose(R, t)
    assert E.shape == (3, 3, 3)
    torch.testing.assert_close(essential_from_pose(R, t[..., None]), E)
    # kornia's two-absolute-poses version with camera 1 at the origin
    eye = torch.eye(3, dtype=R.dtype).expand(3, 3, 3)
    torch.testing.assert_close(
        essential_from_Rt(eye, torch.zeros(3, 3, 1, dtype=R.dtype), R, t[..., None]), E
    )
    x1 = torch.cat([x[..., :2], torch.ones(3, 20, 1, dtype=x.dtype)], -1)
    x2 = torch.cat([x[..., 2:], torch.ones(3, 20, 1, dtype=x.dtype)], -1)
    residual = torch.einsum("bni,bij,bnj->bn", x2, E, x1)
    assert residual.abs().max() < 1e-12
    # a single pose, unbatched
    torch.testing.assert_close(essential_from_pose(R[0], t[0]), E[0])
    # numpy in, numpy out, the same matrices
    E_np = essential_from_pose(R.numpy(), t.numpy())
    assert isinstance(E_np, np.ndarray)
    np.testing.assert_allclose(E_np, E.numpy(), atol=1e-15)


def test_essential_projection_is_the_nearest_unit_essential_matrix():
    R, t, _ = normalized_scene_batch(17, 2, 8)
    E = essential_from_pose(R, t)
    g = torch.Generator().manual_seed(17)
    noisy = 3.0 * E + 0.01 * torch.randn(E.shape, generator=g, dtype=E.dtype)
    P = essential_projection(noisy)
    assert P.shape == (2, 3, 3) and P.dtype == torch.float64
    s = torch.linalg.svdvals(P)
    torch.testing.assert_close(s, torch.tensor([[1.0, 1.0, 0.0]] * 2, dtype=E.dtype) / 2 ** 0.5,
                               atol=1e-12, rtol=0)
    assert sign_free_err(P, E) < 1e-2                      # close to the matrix it came from
    torch.testing.assert_close(essential_projection(P), P)  # essential already: unchanged
    # numpy comes back as float64 numpy; shapes are checked
    P_np = essential_projection(noisy[0].numpy().astype(np.float32))
    assert isinstance(P_np, np.ndarray) and P_np.dtype == np.float64
    np.testing.assert_allclose(P_np, P[0].numpy(), atol=1e-6)
    with pytest.raises(ValueError, match=r"\(\*, 3, 3\)"):
        essential_projection(np.eye(2))


def test_rotation_error_known_angle():
    R = rotation([0.3, -1.0, 0.5], 10.0)
    err = rotation_error_deg(R, np.eye(3))
    assert isinstance(err, np.ndarray)
    np.testing.assert_allclose(err, 10.0, atol=1e-9)
    Rs = torch.as_tensor(np.stack([R, R.T, np.eye(3)]))
    err_t = rotation_error_deg(Rs, torch.eye(3, dtype=torch.float64).expand(3, 3, 3))
    assert isinstance(err_t, torch.Tensor) and err_t.shape == (3,)
    torch.testing.assert_close(
        err_t, torch.tensor([10.0, 10.0, 0.0], dtype=torch.float64), atol=1e-6, rtol=0
    )
    # 180 degrees: acos argument clamped, no NaN
    err_180 = rotation_error_deg(rotation([0, 0, 1], 180.0) * (1 + 1e-12), np.eye(3))
    np.testing.assert_allclose(err_180, 180.0, atol=1e-3)


def test_translation_error():
    t = np.array([0.2, -0.5, 1.0])
    np.testing.assert_allclose(translation_error_deg(t, -3.0 * t), 0.0, atol=1e-5)
    np.testing.assert_allclose(
        translation_error_deg(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])), 90.0
    )
    np.testing.assert_allclose(
        translation_error_deg(np.array([1.0, 1.0, 0]), np.array([-1.0, 0, 0])), 45.0
    )
    tt = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out = translation_error_deg(tt[..., None], torch.tensor([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    assert isinstance(out, torch.Tensor) and out.shape == (2,)
    torch.testing.assert_close(out, torch.tensor([0.0, 90.0]))  # zero-length t counts as 90


def test_pose_error():
    R_gt = rotation([1, 2, 3], 30.0)
    t_gt = np.array([1.0, 0.0, 0.0])
    assert pose_error_deg(None, t_gt, R_gt, t_gt) == (180.0, 90.0)
    assert pose_error_deg(R_gt, None, R_gt, t_gt) == (180.0, 90.0)
    eR, et = pose_error_deg(rotation([1, 2, 3], 20.0), np.array([1.0, 1.0, 0.0]), R_gt, t_gt)
    np.testing.assert_allclose([eR, et], [10.0, 45.0], atol=1e-6)


# ----------------------------------------------------------------------------------------------
# OpenCV helpers
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_recover_pose_noise_free(dtype):
    rng = np.random.default_rng(12)
    R_gt, t_gt, x1, x2 = normalized_scene(rng, 100)
    E = essential_from_pose(torch.as_tensor(R_gt), torch.as_tensor(t_gt)).numpy()
    E = -E / np.linalg.norm(E)  # scale and sign of E do not matter
    R, t, inl, n_good = recover_pose(E.astype(dtype), x1.astype(dtype), x2.astype(dtype))
    assert R.shape == (3, 3) and t.shape == (3,) and inl.shape == (100,) and inl.dtype == bool
    assert n_good == 100 and inl.all()
    tol = 1e-3 if dtype == np.float64 else 5e-2
    assert rotation_error_deg(R, R_gt) < tol
    assert translation_error_deg(t, t_gt) < tol
    assert np.dot(t, t_gt) > 0  # cheirality picks the right sign, not just the direction


def test_recover_pose_with_mask():
    rng = np.random.default_rng(13)
    R_gt, t_gt, x1, x2 = normalized_scene(rng, 50)
    E = essential_from_pose(torch.as_tensor(R_gt), torch.as_tensor(t_gt)).numpy()
    mask = np.arange(50) % 3 != 0
    R, _, inl, n_good = recover_pose(E, x1, x2, mask=mask)
    assert n_good == mask.sum() == inl.sum()
    assert not inl[~mask].any()
    assert rotation_error_deg(R, R_gt) < 1e-3


def test_virtual_correspondences():
    rng = np.random.default_rng(14)
    R, t, _, _ = normalized_scene(rng, 8)
    E = essential_from_pose(torch.as_tensor(R), torch.as_tensor(t)).numpy()
    v = virtual_correspondences(E)
    assert v.shape == (400, 4) and v.dtype == np.float32
    d = symmetric_epipolar_distance(
        torch.as_tensor(v, dtype=torch.float64)[None], torch.as_tensor(E)[None]
    )
    assert d.max().item() < 1e-8
    # the grid points were only moved onto the geometry, not replaced
    g = np.arange(-1, 1, 0.1)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    assert np.abs(v[:, :2] - grid).max() < 0.5 and np.abs(v[:, 2:] - grid).max() < 0.5
    assert virtual_correspondences(E, step=0.2).shape == (100, 4)


# ----------------------------------------------------------------------------------------------
# shape errors
# ----------------------------------------------------------------------------------------------

_T = torch.zeros
_I = torch.eye(3)

SHAPE_CASES = [
    (normalize_keypoints, (_T(5, 3), _I), r"\(\*, N, 2\)"),
    (normalize_keypoints, (_T(5, 2), _T(3, 4)), r"\(\*, 3, 3\)"),
    (normalize_keypoints, (_T(2, 5, 2), _I.expand(3, 3, 3)), r"broadcast"),
    (normalize_correspondences, (_T(5, 2), _T(6, 2), _I, _I), r"same N"),
    (
        normalize_correspondences,
        (_T(5, 2), _T(5, 2), _I, _T(2, 3)),
        r"K2 must have shape \(\*, 3, 3\)",
    ),
    (weighted_eight_point, (_T(5, 4), _T(5)), r"\(B, N, 4\)"),
    (weighted_eight_point, (_T(2, 5, 4), _T(2, 6)), r"\(B, N\)"),
    (symmetric_epipolar_distance, (_T(2, 5, 3), _T(2, 3, 3)), r"\(B, N, 4\)"),
    (symmetric_epipolar_distance, (_T(2, 5, 4), _T(3, 3, 3)), r"\(B, 3, 3\)"),
    (sampson_distance, (_T(2, 5, 4), _T(2, 3, 4)), r"\(B, 3, 3\)"),
    (essential_from_pose, (_T(3, 4), _T(3)), r"\(\*, 3, 3\)"),
    (essential_from_pose, (_I, _T(4)), r"\(\*, 3\) or \(\*, 3, 1\)"),
    (rotation_error_deg, (np.zeros((3, 4)), np.eye(3)), r"\(\*, 3, 3\)"),
    (translation_error_deg, (np.zeros(3), np.zeros(2)), r"\(\*, 3\) or \(\*, 3, 1\)"),
    (recover_pose, (np.eye(3), np.zeros((5, 3)), np.zeros((5, 3))), r"\(N, 2\)"),
    (recover_pose, (np.eye(3), np.zeros((5, 2)), np.zeros((5, 2)), np.ones(4, bool)), r"\(N,\)"),
    (recover_pose, (np.eye(4), np.zeros((5, 2)), np.zeros((5, 2))), r"\(3, 3\)"),
    (virtual_correspondences, (np.eye(2),), r"\(3, 3\)"),
]


@pytest.mark.parametrize("fn,args,expected", SHAPE_CASES, ids=lambda v: getattr(v, "__name__", ""))
def test_shape_errors(fn, args, expected):
    with pytest.raises(ValueError, match=expected) as info:
        fn(*args)
    assert "got" in str(info.value)  # the actual shape is reported too


# ----------------------------------------------------------------------------------------------
# gradients
# ----------------------------------------------------------------------------------------------


def test_gradcheck_symmetric_distance():
    g = torch.Generator().manual_seed(15)
    x = (torch.rand(2, 5, 4, generator=g, dtype=torch.float64) - 0.5).requires_grad_()
    E = torch.randn(2, 3, 3, generator=g, dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(symmetric_epipolar_distance, (x, E))


def test_gradcheck_weighted_eight_point():
    # noisy correspondences keep the two smallest eigenvalues of M apart (well-conditioned);
    # E E^T-style outer product of the 9-vector removes the arbitrary eigenvector sign
    _, _, x = normalized_scene_batch(16, 2, 12)
    g = torch.Generator().manual_seed(16)
    x = (x + 0.02 * torch.randn(x.shape, generator=g, dtype=x.dtype)).requires_grad_()
    w = (0.5 + torch.rand(2, 12, generator=g, dtype=x.dtype)).requires_grad_()

    def f(x, w):
        e = weighted_eight_point(x, w).reshape(2, 9)
        return e[:, :, None] * e[:, None, :]

    assert torch.autograd.gradcheck(f, (x, w))


def test_conditioned_eight_point_recovers_true_E_and_beats_official_on_narrow_fov():
    """Hartley-conditioned weighted eight-point: exact on noiseless points, and on noisy
    narrow-FOV points closer to the true E than the official formulation with the same weights."""
    g = torch.Generator().manual_seed(3)
    R = torch.tensor(cv2.Rodrigues(np.array([0.05, -0.2, 0.03]))[0], dtype=torch.float64)
    t = torch.tensor([0.9, 0.1, 0.3], dtype=torch.float64)
    E_true = essential_from_pose(R[None], t[None])[0]
    E_true = E_true / E_true.norm()
    X = torch.cat([torch.rand(300, 2, generator=g, dtype=torch.float64) * 2 - 1,
                   torch.rand(300, 1, generator=g, dtype=torch.float64) * 4 + 4], dim=1)
    X = X * torch.tensor([0.3, 0.3, 1.0], dtype=torch.float64)   # ~ 17 deg field of view
    x1 = X[:, :2] / X[:, 2:]
    Xc = X @ R.T + t
    x2 = Xc[:, :2] / Xc[:, 2:]
    x = torch.cat([x1, x2], dim=1)[None]
    w = torch.full((1, 300), 1.0 / 300, dtype=torch.float64)

    def err(E):
        E = E[0] / E[0].norm()
        return min((E - E_true).norm().item(), (E + E_true).norm().item())

    assert err(weighted_eight_point(x, w, conditioned=True)) < 1e-8
    noisy = x + torch.randn(x.shape, generator=g, dtype=torch.float64) * 1e-3
    assert err(weighted_eight_point(noisy, w, conditioned=True)) < \
        err(weighted_eight_point(noisy, w)) * 0.8


def test_reweighted_eight_point_rejects_weighted_outliers_and_reduces_to_one_solve():
    """With 11 % of the weight on outliers (a third of the points at a quarter of the inliers'
    weight, a selective but imperfect network) one solve is far off; the re-solves with falling
    thresholds (the network's verification score) recover E; no thresholds = one solve."""
    from bclfilter.geometry import reweighted_eight_point

    x, E_true = two_view_with_outliers()
    w = torch.ones(1, x.shape[1], dtype=torch.float64)
    w[0, 200:] = 0.25

    def err(E):
        E = E[0] / E[0].norm()
        return min((E - E_true).norm().item(), (E + E_true).norm().item())

    once = weighted_eight_point(x, w, conditioned=True)
    assert torch.equal(reweighted_eight_point(x, w, (), conditioned=True), once)
    assert err(once) > 1.0
    ths = np.geomspace(1e-4, 1e-7, 10)
    three = np.geomspace(1e-4, 1e-7, 3)
    assert err(reweighted_eight_point(x, w, three, conditioned=True)) < 0.01
    assert err(reweighted_eight_point(x, w, ths, conditioned=True)) < 1e-3


def test_reweighted_eight_point_is_differentiable():
    from bclfilter.geometry import reweighted_eight_point

    x, _ = two_view_with_outliers(n_in=40, n_out=10)
    w = torch.rand(1, x.shape[1], dtype=torch.float64, requires_grad=True)
    E = reweighted_eight_point(x, w, (1e-4, 1e-5), conditioned=True)
    (E[0, 0, 1] * E[0, 1, 0]).backward()
    assert w.grad is not None and torch.isfinite(w.grad).all() and w.grad.abs().sum() > 0


def _fundamental(K1, K2, R, t):
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(K2).T @ tx @ R @ np.linalg.inv(K1)


def test_bougnoux_recovers_two_different_focal_lengths():
    from bclfilter.geometry import bougnoux_focals
    rng = np.random.default_rng(3)
    R = cv2.Rodrigues(rng.normal(size=3) * 0.2)[0]
    t = rng.normal(size=3)
    K1 = np.array([[900.0, 0, 320], [0, 900, 240], [0, 0, 1]])
    K2 = np.array([[1300.0, 0, 330], [0, 1300, 250], [0, 0, 1]])
    F = _fundamental(K1, K2, R, t) * 7.0                  # any scale of F
    f1, f2 = bougnoux_focals(F, (320, 240), (330, 250))
    assert f1 == pytest.approx(900.0, rel=1e-6) and f2 == pytest.approx(1300.0, rel=1e-6)
    # a wrong principal point moves the answer: the formula uses it
    g1, _ = bougnoux_focals(F, (300, 240), (330, 250))
    assert abs(g1 - 900.0) > 1.0


def test_bougnoux_is_nan_where_the_squared_focal_is_negative():
    from bclfilter.geometry import bougnoux_focals
    # principal axes that meet (rotation about the baseline's normal through both centres)
    # make the formula 0/0 or negative; an arbitrary F of the wrong kind gives no focal
    F = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])   # pure x-translation
    f1, f2 = bougnoux_focals(F, (0, 0), (0, 0))
    assert np.isnan(f1) and np.isnan(f2)
    with pytest.raises(ValueError, match=r"F.*\(3, 3\)"):
        bougnoux_focals(np.eye(2), (0, 0), (0, 0))
    with pytest.raises(ValueError, match=r"pp1.*\(2,\)"):
        bougnoux_focals(np.eye(3), (0, 0, 1), (0, 0))


def test_equal_singular_value_cost_is_zero_at_the_true_focal():
    from bclfilter.geometry import equal_singular_value_cost
    rng = np.random.default_rng(4)
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    F = _fundamental(K, K, cv2.Rodrigues(rng.normal(size=3) * 0.3)[0], rng.normal(size=3))
    grid = np.linspace(400, 1600, 121)                    # 10 px steps, 800 on the grid
    cost = equal_singular_value_cost(F, grid, (320, 240), (320, 240))
    assert cost.shape == (121,)
    assert grid[cost.argmin()] == pytest.approx(800.0)
    assert cost.min() < 1e-9 and cost.max() > 1e-2
