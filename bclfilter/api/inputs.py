"""Matcher outputs as ``filter_matches`` / ``find_essential_torch`` inputs.

Recognised, besides ``cv2.KeyPoint`` / ``cv2.DMatch`` lists and plain arrays:

* a LightGlue / SuperGlue / hloc style dict (``dict`` or any mapping):
  ``keypoints0``, ``keypoints1`` ``(B, N_i, 2)`` or ``(N_i, 2)`` pixels, and either
  ``matches0`` ``(B, N_0)`` / ``(N_0,)`` integer indices into ``keypoints1`` with ``-1`` for
  "unmatched" (SuperGlue, LightGlue, hloc's match files) or ``matches`` ``(M, 2)`` index pairs
  (LightGlue's pruned output; a list of one ``(M, 2)`` per pair is accepted too); optional
  per-match scores (``scores``, ``matching_scores0``) are filtered along;
* kornia local affine frames (LAFs) ``(B, N, 2, 3)`` or ``(N, 2, 3)`` as keypoints: their
  centres ``laf[..., :, 2]`` are the keypoints (``kornia.feature.get_laf_center``).

Types round-trip: a dict comes back as a dict of the same keys and types with the rejected
matches removed (``matches0``: set to ``-1``; ``matches``: rows dropped; scores: dropped or
zeroed alike); tensors stay tensors on their device, arrays stay arrays.

    kept = bclfilter.filter_matches({**feats0_1, **matches01}, K1=K, K2=K)   # LightGlue
    kept = bclfilter.filter_matches(lafs1, lafs2, idxs, K1, K2)              # kornia
    pts1, pts2, valid = bclfilter.api.inputs.matched_keypoints(pred)             # torch API
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Callable

import numpy as np
import torch

__all__ = ["MATCH_KEYS", "SCORE_KEYS", "is_laf", "is_matcher_output", "laf_centers",
           "matched_keypoints", "split_matcher_output"]

#: Keys of the matches in a matcher's output dict, in order of preference.
MATCH_KEYS = ("matches0", "matches")
#: Keys of per-match scores filtered along with the matches.
SCORE_KEYS = ("scores", "matching_scores0", "matching_scores")


def is_matcher_output(value) -> bool:
    """True for a mapping with ``keypoints0`` and ``keypoints1`` (LightGlue/SuperGlue/hloc)."""
    return isinstance(value, Mapping) and "keypoints0" in value and "keypoints1" in value


def is_laf(value) -> bool:
    """True for a kornia LAF tensor/array ``(B, N, 2, 3)`` or ``(N, 2, 3)``."""
    shape = tuple(getattr(value, "shape", ()))
    return len(shape) in (3, 4) and shape[-2:] == (2, 3)


def laf_centers(laf):
    """Keypoint centres of kornia LAFs: ``(B, N, 2, 3)`` -> ``(B, N, 2)``, ``(N, 2, 3)`` ->
    ``(N, 2)``, same type (tensor or array)."""
    if not is_laf(laf):
        raise ValueError(f"LAFs must have shape (B, N, 2, 3) or (N, 2, 3), got "
                         f"{tuple(getattr(laf, 'shape', ()))}")
    return laf[..., :, 2]


def _drop_batch(name: str, value, ndim_unbatched: int):
    """``value`` without a leading batch dim of 1 (an unbatched value is returned as is)."""
    if isinstance(value, (list, tuple)) and value and hasattr(value[0], "shape"):
        # LightGlue's pruned `matches` / `scores`: a list with one (M, 2) / (M,) per pair
        if len(value) != 1:
            raise ValueError(f"{name} holds {len(value)} pairs; filter_matches takes one pair "
                             f"(split it into one dict per pair for filter_matches_batch, or "
                             f"use find_essential_torch with matched_keypoints)")
        return value[0], "list"
    shape = tuple(getattr(value, "shape", ()))
    if len(shape) == ndim_unbatched + 1:
        if shape[0] != 1:
            raise ValueError(f"{name} has a batch of {shape[0]} pairs {shape}; filter_matches "
                             f"takes one pair (split it into one dict per pair for "
                             f"filter_matches_batch, or use find_essential_torch with "
                             f"matched_keypoints)")
        return value[0], "batched"
    if len(shape) != ndim_unbatched:
        raise ValueError(f"{name} must have {ndim_unbatched} dims (or {ndim_unbatched + 1} "
                         f"with a batch of 1), got shape {shape}")
    return value, None


def _index_array(name: str, value) -> np.ndarray:
    arr = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    if arr.dtype.kind not in "iu":
        raise TypeError(f"{name} must hold integer match indices, got dtype {arr.dtype} "
                        f"(scores or coordinates by mistake?)")
    return arr.astype(np.int64)


def _restore(like, values: np.ndarray):
    """``values`` in the type (and device / dtype) of ``like``."""
    if isinstance(like, torch.Tensor):
        return torch.as_tensor(values, device=like.device).to(like.dtype)
    return np.asarray(values).astype(np.asarray(like).dtype, copy=False)


def split_matcher_output(data: Mapping) -> tuple[Any, Any, np.ndarray, Callable]:
    """A matcher's output dict of ONE pair -> ``(kp1, kp2, pairs (M, 2) int64, rebuild)``.

    ``rebuild(keep)`` with ``keep`` an ``(M,)`` bool mask over ``pairs`` returns a new dict
    (the input's keys and types) with the rejected matches removed.

    Raises:
        ValueError: missing keys, a batch of more than one pair, bad shapes.
        TypeError: float match indices.
    """
    if not is_matcher_output(data):
        raise ValueError(f"a matcher output needs 'keypoints0' and 'keypoints1', got keys "
                         f"{sorted(map(str, data))}")
    key = next((k for k in MATCH_KEYS if k in data), None)
    if key is None:
        raise ValueError(f"a matcher output needs 'matches0' (N0,) with -1 for unmatched or "
                         f"'matches' (M, 2), got keys {sorted(map(str, data))}")
    kp1, _ = _drop_batch("keypoints0", data["keypoints0"], 2)
    kp2, _ = _drop_batch("keypoints1", data["keypoints1"], 2)
    raw = data[key]
    if key == "matches0":
        m0_raw, batched = _drop_batch("matches0", raw, 1)
        m0 = _index_array("matches0", m0_raw)
        if m0.shape[0] != len(kp1):
            raise ValueError(f"matches0 must hold one entry per keypoints0 ({len(kp1)}), got "
                             f"{m0.shape[0]}")
        if (m0 < -1).any():
            raise ValueError(f"matches0 uses -1 for 'unmatched'; got {int(m0.min())}")
        src = np.flatnonzero(m0 >= 0)
        pairs = np.stack([src, m0[src]], axis=1)
    else:
        m, batched = _drop_batch("matches", raw, 2)
        pairs = _index_array("matches", m)
        if pairs.size == 0:
            pairs = pairs.reshape(0, 2)
        if pairs.ndim != 2 or pairs.shape[1] != 2:
            raise ValueError(f"matches must have shape (M, 2), got {pairs.shape}")
        src = None

    def rebuild(keep: np.ndarray) -> dict:
        keep = np.asarray(keep, dtype=bool)
        out = dict(data)
        if key == "matches0":
            m0_new = np.full(len(kp1), -1, np.int64)
            m0_new[src[keep]] = pairs[keep, 1]
            value = _restore(m0_raw, m0_new)
            if batched == "batched":
                value = value[None]
            out[key] = value
            removed = np.zeros(len(kp1), bool)
            removed[src[~keep]] = True
            for s in SCORE_KEYS:  # per-keypoint scores: zero where the match was removed
                if s in data and tuple(np.shape(data[s]))[-1:] == (len(kp1),):
                    sc = data[s]
                    if isinstance(sc, torch.Tensor):
                        out[s] = sc.masked_fill(torch.as_tensor(removed, device=sc.device), 0)
                    else:
                        out[s] = np.where(removed, 0, sc).astype(np.asarray(sc).dtype)
        else:
            out[key] = _select(raw, keep, batched)
            for s in SCORE_KEYS:  # per-match scores: rows dropped alike
                if s in data:
                    out[s] = _select(data[s], keep, _drop_batch(s, data[s], 1)[1])
        return out

    return kp1, kp2, pairs, rebuild


def _select(value, keep: np.ndarray, batched):
    if batched == "list":
        return type(value)([_select(value[0], keep, None)])
    if batched == "batched":
        return _select(value[0], keep, None)[None]
    if isinstance(value, torch.Tensor):
        return value[torch.as_tensor(keep, device=value.device)]
    return np.asarray(value)[keep]


def matched_keypoints(data: Mapping):
    """A matcher's output dict -> matched coordinates for ``find_essential_torch``.

    Args:
        data: ``keypoints0`` ``(B, N0, 2)``, ``keypoints1`` ``(B, N1, 2)`` tensors and
            ``matches0`` ``(B, N0)`` (``-1`` unmatched), or ``(N0, 2)`` / ``(N0,)`` for one
            pair.
    Returns:
        ``(kpts1 (B, N0, 2), kpts2 (B, N0, 2), mask (B, N0) bool)``: row ``j`` of pair ``b``
        is keypoint ``j`` of image 0 and its match in image 1 where ``mask[b, j]`` (zeros
        elsewhere), ready for ``find_essential_torch(kpts1, kpts2, K1, K2, mask=mask)``.
    """
    if not is_matcher_output(data) or "matches0" not in data:
        raise ValueError("matched_keypoints needs a dict with 'keypoints0', 'keypoints1' and "
                         "'matches0' (B, N0) tensors")
    k0, k1, m0 = (torch.as_tensor(data[k]) for k in ("keypoints0", "keypoints1", "matches0"))
    if k0.ndim == 2:
        k0, k1, m0 = k0[None], k1[None], m0[None]
    if k0.ndim != 3 or k1.ndim != 3 or m0.shape != k0.shape[:2]:
        raise ValueError(f"expected keypoints0 (B, N0, 2), keypoints1 (B, N1, 2), matches0 "
                         f"(B, N0), got {tuple(k0.shape)}, {tuple(k1.shape)}, "
                         f"{tuple(m0.shape)}")
    if m0.is_floating_point():
        raise TypeError(f"matches0 must hold integer indices, got dtype {m0.dtype}")
    valid = m0 >= 0
    idx = m0.clamp_min(0).long()
    kpts2 = torch.gather(k1, 1, idx.unsqueeze(-1).expand(-1, -1, 2))
    zero = torch.zeros((), dtype=k0.dtype, device=k0.device)
    return (torch.where(valid[..., None], k0, zero), torch.where(valid[..., None], kpts2, zero),
            valid)
