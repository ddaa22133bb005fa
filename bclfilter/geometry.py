"""Two-view geometry used by BCLNet: normalization, weighted eight-point, epipolar errors, pose.

Shape notation, used in every docstring here: ``B`` pairs, ``N`` correspondences, ``M`` virtual
correspondences; ``*`` stands for any number (also zero) of leading batch dims. A correspondence
is a row ``[x1 y1 x2 y2]`` of normalized camera coordinates (``K^-1`` applied) and the epipolar
convention is ``x2^T E x1 = 0`` with ``E = [t]x R`` for the motion ``X2 = R X1 + t``.

The torch functions work on any device, in float32 and float64, batched, and are differentiable
where that makes sense. ``recover_pose`` and ``virtual_correspondences`` are numpy / OpenCV
functions. Input shapes are checked only by the public functions, which raise ``ValueError``
naming the expected and the actual shape.
"""

from __future__ import annotations

import math
from typing import Union

import cv2
import numpy as np
import torch
from kornia.geometry.conversions import convert_points_to_homogeneous
from kornia.geometry.epipolar import cross_product_matrix, sampson_epipolar_distance

__all__ = [
    "bougnoux_focals",
    "equal_singular_value_cost",
    "essential_from_pose",
    "essential_projection",
    "normalize_correspondences",
    "normalize_keypoints",
    "pose_error_deg",
    "recover_pose",
    "reweighted_eight_point",
    "rotation_error_deg",
    "sampson_distance",
    "symmetric_epipolar_distance",
    "translation_error_deg",
    "virtual_correspondences",
    "weighted_eight_point",
]

ArrayLike = Union[torch.Tensor, np.ndarray]  # runtime alias: no `|` on Python 3.9


# ----------------------------------------------------------------------------------------------
# private helpers (no shape checks here: the public functions check their inputs)
# ----------------------------------------------------------------------------------------------


def _shape_msg(name: str, expected: str, actual) -> str:
    return f"{name} must have shape {expected}, got {tuple(actual)}"


def _raise_if_singular(K: torch.Tensor, name: str) -> None:
    # A relative singular-value test (like numpy's matrix_rank tolerance, with some margin) is
    # scale-free, unlike det(K) ~ 0; it has to sync with the device to raise, which is acceptable
    # for a once-per-batch check.
    s = torch.linalg.svdvals(K.detach())
    tol = 30.0 * torch.finfo(K.dtype).eps
    if bool((s[..., -1] <= s[..., 0] * tol).any()):
        raise ValueError(
            f"{name} is singular or numerically ill-conditioned (smallest/largest singular value "
            f"<= {tol:.1e}); intrinsics of shape (*, 3, 3) must be invertible"
        )


def _apply_inverse_intrinsics(kp: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    # Hand-written: kornia's normalize_points_with_intrinsics ignores the skew entry K[0, 1].
    # solve(K, [u v 1]^T) instead of inverse(K) @ ... for accuracy; batch dims broadcast.
    kp_h = convert_points_to_homogeneous(kp)  # (*, N, 3)
    sol = torch.linalg.solve(K, kp_h.transpose(-1, -2))  # (*, 3, N)
    return sol[..., :2, :].transpose(-1, -2)


def _translation_vector(t: torch.Tensor) -> torch.Tensor:
    """``(*, 3)`` or ``(*, 3, 1)`` -> ``(*, 3)`` (shape already checked by the caller)."""
    return t if t.shape[-1] == 3 else t[..., 0]


def _t_shape_ok(t: torch.Tensor) -> bool:
    return (t.ndim >= 1 and t.shape[-1] == 3) or (t.ndim >= 2 and tuple(t.shape[-2:]) == (3, 1))


def _as_tensor(x) -> torch.Tensor:
    # a read-only array (PoseLib's pose, a memory map) is copied: torch warns on sharing it
    if isinstance(x, np.ndarray) and not x.flags.writeable:
        x = x.copy()
    return torch.as_tensor(x)


def _to_torch_pair(a: ArrayLike, b: ArrayLike) -> tuple[torch.Tensor, torch.Tensor, bool]:
    """Both inputs as torch (promoted float dtype, the tensor's device); True if both were numpy."""
    as_numpy = not isinstance(a, torch.Tensor) and not isinstance(b, torch.Tensor)
    ta, tb = _as_tensor(a), _as_tensor(b)
    device = ta.device if isinstance(a, torch.Tensor) else tb.device
    dtype = torch.promote_types(ta.dtype, tb.dtype)
    if not dtype.is_floating_point:
        dtype = torch.float64
    return ta.to(device=device, dtype=dtype), tb.to(device=device, dtype=dtype), as_numpy


def _back(x: torch.Tensor, as_numpy: bool) -> ArrayLike:
    return x.detach().cpu().numpy() if as_numpy else x


# ----------------------------------------------------------------------------------------------
# normalization
# ----------------------------------------------------------------------------------------------


def normalize_keypoints(kp: ArrayLike, K: ArrayLike) -> ArrayLike:
    """Pixel coordinates to normalized camera coordinates with a general (skewed) ``K``.

    Returns the first two entries of ``K^-1 [u v 1]^T`` (no division by the third one, which is
    1 for the usual ``K`` with last row ``[0 0 1]``).

    Args:
        kp: ``(*, N, 2)`` pixel coordinates ``[u v]``.
        K: ``(*, 3, 3)`` intrinsics; leading dims broadcast with those of ``kp``.

    Returns:
        ``(*, N, 2)`` normalized coordinates ``[x y]``; numpy when both inputs are numpy.

    Raises:
        ValueError: on a wrong shape, or if ``K`` is singular.
    """
    kp, K, as_numpy = _to_torch_pair(kp, K)
    if kp.ndim < 2 or kp.shape[-1] != 2:
        raise ValueError(_shape_msg("kp", "(*, N, 2)", kp.shape))
    if K.ndim < 2 or tuple(K.shape[-2:]) != (3, 3):
        raise ValueError(_shape_msg("K", "(*, 3, 3)", K.shape))
    try:
        torch.broadcast_shapes(kp.shape[:-2], K.shape[:-2])
    except RuntimeError:
        raise ValueError(
            f"leading dims * of kp (*, N, 2) and K (*, 3, 3) must broadcast, "
            f"got {tuple(kp.shape)} and {tuple(K.shape)}"
        ) from None
    _raise_if_singular(K, "K")
    return _back(_apply_inverse_intrinsics(kp, K), as_numpy)


def normalize_correspondences(
    kp1: torch.Tensor, kp2: torch.Tensor, K1: torch.Tensor, K2: torch.Tensor
) -> torch.Tensor:
    """Normalize matched pixel coordinates of two (possibly different) cameras.

    Args:
        kp1: ``(*, N, 2)`` pixel coordinates in image 1.
        kp2: ``(*, N, 2)`` pixel coordinates in image 2.
        K1: ``(*, 3, 3)`` intrinsics of camera 1.
        K2: ``(*, 3, 3)`` intrinsics of camera 2.

    Returns:
        ``(*, N, 4)`` rows ``[x1 y1 x2 y2]``.

    Raises:
        ValueError: on a wrong shape, or if ``K1`` or ``K2`` is singular.
    """
    for name, kp in (("kp1", kp1), ("kp2", kp2)):
        if kp.ndim < 2 or kp.shape[-1] != 2:
            raise ValueError(_shape_msg(name, "(*, N, 2)", kp.shape))
    for name, K in (("K1", K1), ("K2", K2)):
        if K.ndim < 2 or tuple(K.shape[-2:]) != (3, 3):
            raise ValueError(_shape_msg(name, "(*, 3, 3)", K.shape))
    if kp1.shape[-2] != kp2.shape[-2]:
        raise ValueError(
            f"kp1 and kp2 must both be (*, N, 2) with the same N, "
            f"got {tuple(kp1.shape)} and {tuple(kp2.shape)}"
        )
    try:
        lead = torch.broadcast_shapes(kp1.shape[:-2], kp2.shape[:-2], K1.shape[:-2], K2.shape[:-2])
    except RuntimeError:
        raise ValueError(
            "leading dims * of kp1, kp2 (*, N, 2) and K1, K2 (*, 3, 3) must broadcast, got "
            f"{tuple(kp1.shape)}, {tuple(kp2.shape)}, {tuple(K1.shape)}, {tuple(K2.shape)}"
        ) from None
    _raise_if_singular(K1, "K1")
    _raise_if_singular(K2, "K2")
    x1 = _apply_inverse_intrinsics(kp1, K1)
    x2 = _apply_inverse_intrinsics(kp2, K2)
    n = kp1.shape[-2]
    x1 = x1.expand(*lead, n, 2)
    x2 = x2.expand(*lead, n, 2)
    return torch.cat([x1, x2], dim=-1)


# ----------------------------------------------------------------------------------------------
# essential matrix estimation and epipolar errors
# ----------------------------------------------------------------------------------------------


def weighted_eight_point(x: torch.Tensor, weights: torch.Tensor, *,
                         conditioned: bool = False) -> torch.Tensor:
    """Weighted eight-point essential matrix, in the official BCLNet formulation.

    Design-matrix rows ``[x2*x1, x2*y1, x2, y2*x1, y2*y1, y2, x1, y1, 1]``;
    ``M = X^T diag(w) X``; ``E`` is the eigenvector of ``M`` for its smallest eigenvalue
    (batched ``torch.linalg.eigh`` on the input's device), reshaped row-major and divided by its
    Frobenius norm. No rank-2 projection and no weight normalization; the sign is arbitrary.
    Differentiable where the two smallest eigenvalues of ``M`` are distinct.

    Args:
        x: ``(B, N, 4)`` normalized correspondences ``[x1 y1 x2 y2]``.
        weights: ``(B, N)`` weights, used as given.
        conditioned: first move each image's points to their weighted centroid and scale them
            to a weighted mean distance of sqrt(2) (Hartley's normalization, with the eight-point
            weights), solve there, and map E back (``E = T2^T E' T1``). Not in the official
            network; it lowers the design matrix's condition number about tenfold on real
            pairs (docs/decisions.md, "The conditioned eight-point"). ``False`` is the
            official formulation.

    Returns:
        ``(B, 3, 3)`` unit-Frobenius-norm ``E`` with ``x2^T E x1 ~ 0``.
    """
    if x.ndim != 3 or x.shape[-1] != 4:
        raise ValueError(_shape_msg("x", "(B, N, 4)", x.shape))
    if weights.ndim != 2 or tuple(weights.shape) != tuple(x.shape[:2]):
        raise ValueError(_shape_msg("weights", f"(B, N) = {tuple(x.shape[:2])}", weights.shape))
    # Hand-written: a checkpoint of the official network is verified against exactly this
    # formulation; kornia's find_essential (five-point / differently built system) is not it.
    if conditioned:
        T1, T2 = _weighted_hartley(x[..., :2], weights), _weighted_hartley(x[..., 2:], weights)
        x = torch.cat([_affine(x[..., :2], T1), _affine(x[..., 2:], T2)], dim=-1)
    x1, y1, x2, y2 = x.unbind(dim=-1)
    X = torch.stack(
        [x2 * x1, x2 * y1, x2, y2 * x1, y2 * y1, y2, x1, y1, torch.ones_like(x1)], dim=-1
    )  # (B, N, 9)
    M = X.transpose(1, 2) @ (weights.unsqueeze(-1) * X)  # (B, 9, 9)
    _, vecs = torch.linalg.eigh(M)  # ascending eigenvalues
    e = vecs[..., 0]  # (B, 9)
    e = e.reshape(x.shape[0], 3, 3)
    if conditioned:
        e = T2.transpose(1, 2) @ e @ T1
    return e / torch.linalg.norm(e.flatten(1), dim=-1).view(-1, 1, 1)


def _weighted_hartley(p: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)`` similarity taking ``p (B, N, 2)`` to weighted centroid 0 and weighted mean
    distance sqrt(2). Hand-written: kornia's ``normalize_points`` has no per-point weights."""
    w = weights / (weights.sum(dim=1, keepdim=True) + 1e-12)
    c = (w.unsqueeze(-1) * p).sum(dim=1)                                   # (B, 2)
    d = (w * torch.linalg.norm(p - c.unsqueeze(1), dim=-1)).sum(dim=1)    # (B,)
    s = math.sqrt(2.0) / (d + 1e-12)
    T = torch.zeros(p.shape[0], 3, 3, dtype=p.dtype, device=p.device)
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, :2, 2] = -s.unsqueeze(-1) * c
    T[:, 2, 2] = 1.0
    return T


def _affine(p: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """``p (B, N, 2)`` mapped by the affine ``T (B, 3, 3)``."""
    return p @ T[:, :2, :2].transpose(1, 2) + T[:, :2, 2].unsqueeze(1)


def reweighted_eight_point(x: torch.Tensor, weights: torch.Tensor, thresholds, *,
                           conditioned: bool = False, start: torch.Tensor | None = None
                           ) -> torch.Tensor:
    """The weighted eight-point, re-solved with iteratively reweighted least squares.

    First ``E = weighted_eight_point(x, weights)``; then, for each ``th`` in ``thresholds``,
    ``E = weighted_eight_point(x, weights * th / (th + d))`` with ``d`` the squared symmetric
    epipolar distance of every point under the current ``E``: the given weights times the
    inlier score of the network's own verification (``th / (th + d)``, 1 on the epipolar curve,
    0.5 at ``th``). A falling sequence of thresholds (e.g. ``1e-4 ... 1e-7``) narrows the
    support step by step. Differentiable as the eight-point is. Hand-written: neither kornia
    nor OpenCV has a weighted eight-point with per-point weights.

    Args:
        x: ``(B, N, 4)`` normalized correspondences ``[x1 y1 x2 y2]``.
        weights: ``(B, N)`` weights, used as given.
        thresholds: the re-solves' thresholds (normalized units, squared distances); empty
            gives ``weighted_eight_point`` unchanged.
        conditioned: as in :func:`weighted_eight_point`.
        start: ``(B, 3, 3)`` the first solve, where the caller has it already (it must be
            ``weighted_eight_point(x, weights, conditioned=conditioned)``).

    Returns:
        ``(B, 3, 3)`` unit-Frobenius-norm ``E``.
    """
    e = weighted_eight_point(x, weights, conditioned=conditioned) if start is None else start
    for th in thresholds:
        d = symmetric_epipolar_distance(x, e)
        e = weighted_eight_point(x, weights * (th / (th + d)), conditioned=conditioned)
    return e


def symmetric_epipolar_distance(
    x: torch.Tensor, E: torch.Tensor, eps: float = 1e-15
) -> torch.Tensor:
    """Squared symmetric epipolar distance, as the official network's verification step.

    ``d = (x2^T E x1)^2 * (1 / ((E x1)_0^2 + (E x1)_1^2 + eps)
    + 1 / ((E^T x2)_0^2 + (E^T x2)_1^2 + eps))`` with homogeneous ``x1 = [x1 y1 1]``.

    Args:
        x: ``(B, N, 4)`` normalized correspondences ``[x1 y1 x2 y2]``.
        E: ``(B, 3, 3)`` essential (or fundamental) matrices.
        eps: added to both denominators (official value ``1e-15``).

    Returns:
        ``(B, N)`` distances.
    """
    if x.ndim != 3 or x.shape[-1] != 4:
        raise ValueError(_shape_msg("x", "(B, N, 4)", x.shape))
    if E.ndim != 3 or tuple(E.shape) != (x.shape[0], 3, 3):
        raise ValueError(_shape_msg("E", f"(B, 3, 3) = {(x.shape[0], 3, 3)}", E.shape))
    # Hand-written: kornia's symmetrical_epipolar_distance ignores eps (no eps in the
    # denominators, inf where an epipolar line degenerates), while the official network adds
    # eps=1e-15 to both denominators.
    x1 = convert_points_to_homogeneous(x[..., :2])  # (B, N, 3)
    x2 = convert_points_to_homogeneous(x[..., 2:])
    Ex1 = x1 @ E.transpose(1, 2)  # rows (E x1)^T
    Etx2 = x2 @ E  # rows (E^T x2)^T
    num = (x2 * Ex1).sum(dim=-1).square()
    d1 = Ex1[..., 0].square() + Ex1[..., 1].square() + eps
    d2 = Etx2[..., 0].square() + Etx2[..., 1].square() + eps
    return num * (1.0 / d1 + 1.0 / d2)


def sampson_distance(x: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """Squared Sampson distance (kornia's ``sampson_epipolar_distance``).

    Args:
        x: ``(B, N, 4)`` normalized correspondences ``[x1 y1 x2 y2]``.
        E: ``(B, 3, 3)`` essential (or fundamental) matrices.

    Returns:
        ``(B, N)`` squared Sampson distances.
    """
    if x.ndim != 3 or x.shape[-1] != 4:
        raise ValueError(_shape_msg("x", "(B, N, 4)", x.shape))
    if E.ndim != 3 or tuple(E.shape) != (x.shape[0], 3, 3):
        raise ValueError(_shape_msg("E", f"(B, 3, 3) = {(x.shape[0], 3, 3)}", E.shape))
    return sampson_epipolar_distance(x[..., :2], x[..., 2:], E, squared=True)


def essential_from_pose(R: ArrayLike, t: ArrayLike) -> ArrayLike:
    """Essential matrix ``E = [t]x R`` of the relative motion ``X2 = R X1 + t``.

    Args:
        R: ``(*, 3, 3)`` rotations.
        t: ``(*, 3)`` or ``(*, 3, 1)`` translations; leading dims broadcast with those of ``R``.

    Returns:
        ``(*, 3, 3)`` essential matrices (not normalized: ``||E||_F = sqrt(2) |t|``); numpy
        when both inputs are numpy.
    """
    R, t, as_numpy = _to_torch_pair(R, t)
    if R.ndim < 2 or tuple(R.shape[-2:]) != (3, 3):
        raise ValueError(_shape_msg("R", "(*, 3, 3)", R.shape))
    if not _t_shape_ok(t):
        raise ValueError(_shape_msg("t", "(*, 3) or (*, 3, 1)", t.shape))
    tv = _translation_vector(t)
    try:
        torch.broadcast_shapes(R.shape[:-2], tv.shape[:-1])
    except RuntimeError:
        raise ValueError(
            f"leading dims * of R (*, 3, 3) and t (*, 3) must broadcast, "
            f"got {tuple(R.shape)} and {tuple(t.shape)}"
        ) from None
    # kornia's essential_from_Rt wants two absolute camera poses; for a relative pose
    # cross_product_matrix(t) @ R is the same thing.
    return _back(cross_product_matrix(tv) @ R, as_numpy)


def essential_projection(E: ArrayLike) -> ArrayLike:
    """Nearest essential matrix in Frobenius norm, scaled to unit norm: singular values
    ``(1, 1, 0) / sqrt(2)``, so ``cv2.recoverPose`` and ``decomposeEssentialMat`` accept it.

    Args:
        E: ``(*, 3, 3)`` any matrices (e.g. eight-point estimates); torch stays
            differentiable, numpy comes back as float64 numpy.
    Returns:
        ``(*, 3, 3)``.
    """
    as_numpy = not isinstance(E, torch.Tensor)
    E = torch.as_tensor(np.asarray(E, dtype=np.float64)) if as_numpy else E
    if E.ndim < 2 or tuple(E.shape[-2:]) != (3, 3):
        raise ValueError(_shape_msg("E", "(*, 3, 3)", E.shape))
    U, _, Vh = torch.linalg.svd(E)
    s = torch.tensor([1.0, 1.0, 0.0], dtype=E.dtype, device=E.device)
    return _back((U * s[..., None, :]) @ Vh / math.sqrt(2.0), as_numpy)


# ----------------------------------------------------------------------------------------------
# pose errors
# ----------------------------------------------------------------------------------------------


def rotation_error_deg(R_hat: ArrayLike, R_gt: ArrayLike) -> ArrayLike:
    """Geodesic angle between rotations, ``acos(clamp((tr(R_hat^T R_gt) - 1) / 2, -1, 1))``.

    Accepts torch tensors or numpy arrays; returns numpy if both inputs are numpy, otherwise a
    torch tensor (numpy inputs are moved to the tensor's device and dtype).

    Args:
        R_hat: ``(*, 3, 3)`` estimated rotations.
        R_gt: ``(*, 3, 3)`` ground-truth rotations.

    Returns:
        ``(*,)`` angles in degrees, in ``[0, 180]``.
    """
    if np.ndim(R_hat) < 2 or tuple(np.shape(R_hat)[-2:]) != (3, 3):
        raise ValueError(_shape_msg("R_hat", "(*, 3, 3)", np.shape(R_hat)))
    if np.ndim(R_gt) < 2 or tuple(np.shape(R_gt)[-2:]) != (3, 3):
        raise ValueError(_shape_msg("R_gt", "(*, 3, 3)", np.shape(R_gt)))
    Rh, Rg, as_numpy = _to_torch_pair(R_hat, R_gt)
    # Hand-written: kornia has no rotation-error metric; this is the standard geodesic angle.
    cos = ((Rh * Rg).sum(dim=(-2, -1)) - 1.0) / 2.0  # tr(Rh^T Rg) = sum of elementwise product
    return _back(torch.rad2deg(torch.acos(cos.clamp(-1.0, 1.0))), as_numpy)


def translation_error_deg(t_hat: ArrayLike, t_gt: ArrayLike) -> ArrayLike:
    """Angle between translation directions, sign ignored: ``acos(|t_hat.t_gt| / (|t_hat||t_gt|))``.

    A zero-length translation gives 90. Accepts torch tensors or numpy arrays; returns numpy if
    both inputs are numpy, otherwise a torch tensor.

    Args:
        t_hat: ``(*, 3)`` or ``(*, 3, 1)`` estimated translations.
        t_gt: ``(*, 3)`` or ``(*, 3, 1)`` ground-truth translations.

    Returns:
        ``(*,)`` angles in degrees, in ``[0, 90]``.
    """
    for name, t in (("t_hat", t_hat), ("t_gt", t_gt)):
        shp = np.shape(t)
        if not ((len(shp) >= 1 and shp[-1] == 3) or (len(shp) >= 2 and tuple(shp[-2:]) == (3, 1))):
            raise ValueError(_shape_msg(name, "(*, 3) or (*, 3, 1)", shp))
    th, tg, as_numpy = _to_torch_pair(t_hat, t_gt)
    th, tg = _translation_vector(th), _translation_vector(tg)
    # Hand-written: kornia has no translation-direction error; the clamp keeps acos finite and
    # maps a zero-length vector to cos = 0, i.e. 90 degrees.
    den = (torch.linalg.norm(th, dim=-1) * torch.linalg.norm(tg, dim=-1)).clamp_min(
        torch.finfo(th.dtype).tiny
    )
    cos = ((th * tg).sum(dim=-1).abs() / den).clamp(0.0, 1.0)
    return _back(torch.rad2deg(torch.acos(cos)), as_numpy)


def pose_error_deg(
    R_hat: ArrayLike | None,
    t_hat: ArrayLike | None,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
) -> tuple[ArrayLike | float, ArrayLike | float]:
    """Rotation and translation errors of an estimated relative pose.

    ``R_hat`` or ``t_hat`` ``None`` means a failed estimate: returns the floats ``(180.0, 90.0)``.
    Otherwise torch / numpy as in ``rotation_error_deg`` and ``translation_error_deg``.

    Args:
        R_hat: ``(*, 3, 3)`` estimated rotations, or ``None``.
        t_hat: ``(*, 3)`` or ``(*, 3, 1)`` estimated translations, or ``None``.
        R_gt: ``(*, 3, 3)`` ground-truth rotations.
        t_gt: ``(*, 3)`` or ``(*, 3, 1)`` ground-truth translations.

    Returns:
        ``(err_R, err_t)``, each ``(*,)`` in degrees.
    """
    if R_hat is None or t_hat is None:
        return 180.0, 90.0
    return rotation_error_deg(R_hat, R_gt), translation_error_deg(t_hat, t_gt)


# ----------------------------------------------------------------------------------------------
# OpenCV helpers (numpy)
# ----------------------------------------------------------------------------------------------


def recover_pose(
    E: np.ndarray, x1: np.ndarray, x2: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Relative pose from ``E`` by the cheirality check of ``cv2.recoverPose`` (identity K).

    Args:
        E: ``(3, 3)`` essential matrix with ``x2^T E x1 = 0``.
        x1: ``(N, 2)`` NORMALIZED coordinates in image 1.
        x2: ``(N, 2)`` NORMALIZED coordinates in image 2.
        mask: optional ``(N,)`` bool; only these correspondences are used.

    Returns:
        ``(R, t, inliers, n_good)``: ``R`` ``(3, 3)`` and unit ``t`` ``(3,)`` float64 with
        ``X2 = R X1 + t``; ``inliers`` ``(N,)`` bool, the correspondences passing the check;
        ``n_good`` their number.
    """
    E = np.asarray(E)
    x1 = np.asarray(x1)
    x2 = np.asarray(x2)
    if E.shape != (3, 3):
        raise ValueError(_shape_msg("E", "(3, 3)", E.shape))
    if x1.ndim != 2 or x1.shape[1] != 2:
        raise ValueError(_shape_msg("x1", "(N, 2)", x1.shape))
    if x2.shape != x1.shape:
        raise ValueError(_shape_msg("x2", f"(N, 2) = {x1.shape}", x2.shape))
    if mask is not None and np.shape(mask) != (x1.shape[0],):
        raise ValueError(_shape_msg("mask", f"(N,) = {(x1.shape[0],)}", np.shape(mask)))
    E64 = np.ascontiguousarray(E, dtype=np.float64)
    p1 = np.ascontiguousarray(x1, dtype=np.float64)
    p2 = np.ascontiguousarray(x2, dtype=np.float64)
    kwargs = {}
    if mask is not None:
        # OpenCV wants an (N, 1) uint8 mask, nonzero = use
        kwargs["mask"] = np.asarray(mask, dtype=bool).astype(np.uint8).reshape(-1, 1)
    # the cameraMatrix keyword selects the (E, points1, points2, cameraMatrix) overload (OpenCV 5)
    n_good, R, t, out_mask = cv2.recoverPose(E64, p1, p2, cameraMatrix=np.eye(3), **kwargs)
    inliers = np.asarray(out_mask).reshape(-1) > 0  # OpenCV returns (N, 1) uint8, 0/1 or 0/255
    return (
        np.asarray(R, dtype=np.float64),
        np.asarray(t, dtype=np.float64).reshape(3),
        inliers,
        int(n_good),
    )


def virtual_correspondences(E: np.ndarray, step: float = 0.1) -> np.ndarray:
    """Grid correspondences that satisfy the epipolar geometry of ``E`` (for the training loss).

    The grid ``np.arange(-1, 1, step)`` in both axes (``meshgrid``, flattened, x fastest) is used
    as the same points in both images and moved onto the geometry by ``cv2.correctMatches``
    (optimal triangulation correction).

    Args:
        E: ``(3, 3)`` essential matrix with ``x2^T E x1 = 0``.
        step: grid spacing; ``0.1`` gives ``M = 400``.

    Returns:
        ``(M, 4)`` float32 rows ``[x1 y1 x2 y2]``.
    """
    E = np.asarray(E)
    if E.shape != (3, 3):
        raise ValueError(_shape_msg("E", "(3, 3)", E.shape))
    g = np.arange(-1.0, 1.0, step)
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=-1)[None]  # (1, M, 2), as correctMatches wants
    p1, p2 = cv2.correctMatches(np.ascontiguousarray(E, dtype=np.float64), pts, pts.copy())
    return np.concatenate([p1[0], p2[0]], axis=-1).astype(np.float32)


def bougnoux_focals(F: np.ndarray, pp1, pp2) -> tuple[float, float]:
    """Both cameras' focal lengths from a fundamental matrix, by Bougnoux's formula.

    With square pixels, no skew and known principal points, ``F`` fixes the two focal lengths
    in closed form (Bougnoux 1998; Hartley & Zisserman, 2nd ed., sec. 19.4). OpenCV and kornia
    have no such function. The formula is unstable near degenerate motions (principal axes
    that meet, pure forward motion), where ``f^2`` can come out negative: such a focal is
    ``nan``, so that a caller pools the pairs that do give one.

    Args:
        F: ``(3, 3)`` fundamental matrix in pixels, ``x2^T F x1 = 0``.
        pp1, pp2: ``(2,)`` principal points of the two images, in pixels.

    Returns:
        ``(f1, f2)`` in pixels, ``nan`` where the squared focal is not positive or not finite.
    """
    F = np.asarray(F, dtype=np.float64)
    if F.shape != (3, 3):
        raise ValueError(_shape_msg("F", "(3, 3)", F.shape))
    pts = []
    for name, p in (("pp1", pp1), ("pp2", pp2)):
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        if p.shape != (2,):
            raise ValueError(_shape_msg(name, "(2,)", p.shape))
        pts.append(np.append(p, 1.0))
    flat = np.diag([1.0, 1.0, 0.0])

    def squared(F, p, q):
        # camera 1's focal: p its principal point, q the other's, e the epipole in image 2
        e = np.linalg.svd(F.T)[2][-1]
        ex = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
        num = q @ ex @ flat @ F @ np.outer(p, p) @ F.T @ q
        den = q @ ex @ flat @ F @ flat @ F.T @ q
        return -num / den if den != 0 else np.nan

    f = []
    for f2 in (squared(F, pts[0], pts[1]), squared(F.T, pts[1], pts[0])):
        f.append(float(np.sqrt(f2)) if np.isfinite(f2) and f2 > 0 else float("nan"))
    return f[0], f[1]


def equal_singular_value_cost(F: np.ndarray, focals, pp1, pp2) -> np.ndarray:
    """How far ``K2^T F K1`` is from an essential matrix, for candidate shared focal lengths.

    An essential matrix has two equal singular values; with ``K = [[f, 0, cx], [0, f, cy],
    [0, 0, 1]]`` for both images, ``(s1 - s2) / (s1 + s2)`` of ``K2^T F K1`` is zero at the
    true focal (Mendonca & Cipolla 1999). Summed over pairs it is a robust 1-D criterion for a
    camera's focal length where single pairs are degenerate for Bougnoux's formula.

    Args:
        F: ``(3, 3)`` fundamental matrix in pixels.
        focals: ``(M,)`` candidate focal lengths in pixels.
        pp1, pp2: ``(2,)`` principal points in pixels.

    Returns:
        ``(M,)`` costs in ``[0, 1]``.
    """
    F = np.asarray(F, dtype=np.float64)
    if F.shape != (3, 3):
        raise ValueError(_shape_msg("F", "(3, 3)", F.shape))
    f = np.asarray(focals, dtype=np.float64).reshape(-1)
    K = np.zeros((len(f), 2, 3, 3))
    for i, p in enumerate((pp1, pp2)):
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        if p.shape != (2,):
            raise ValueError(_shape_msg(f"pp{i + 1}", "(2,)", p.shape))
        K[:, i, 0, 0] = K[:, i, 1, 1] = f
        K[:, i, :2, 2] = p
        K[:, i, 2, 2] = 1.0
    E = np.swapaxes(K[:, 1], 1, 2) @ F @ K[:, 0]
    s = np.linalg.svd(E, compute_uv=False)
    return (s[:, 0] - s[:, 1]) / np.maximum(s[:, 0] + s[:, 1], 1e-300)
