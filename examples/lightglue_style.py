"""A LightGlue / SuperGlue style matcher output through bclfilter, as tensors.

No network matcher here (nothing is downloaded): a generated pair (bclfilter.bench.synthetic)
supplies keypoints with a ground truth, laid out as LightGlue returns them (before its
``rbd``, remove-batch-dimension, helper):
``keypoints0`` (1, N0, 2), ``keypoints1`` (1, N1, 2), ``matches0``
(1, N0) with -1 for unmatched, ``matching_scores0`` (1, N0). ``filter_matches`` takes the
dict and returns the same dict with the rejected matches set to -1; ``matched_keypoints`` +
``find_essential_torch`` is the batched torch route.

    python examples/lightglue_style.py
"""

import warnings

import numpy as np
import torch

import bclfilter
from bclfilter.api.inputs import matched_keypoints
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs

torch.set_num_threads(1)
rng = np.random.default_rng(0)
pair = generate_pairs(12, 1, SyntheticConfig.from_dict({"n_points": 800,
                                                        "inlier_ratio": 0.35}))[0]
n, extra = pair.n, 200
perm = rng.permutation(n)                               # image-1 order of the partners
kp0 = np.vstack([pair.kp1, rng.uniform(0, 600, (extra, 2))])   # + unmatched keypoints
kp1 = pair.kp2[perm]
matches0 = np.full(n + extra, -1)
matches0[:n] = np.argsort(perm)
pred = {"keypoints0": torch.from_numpy(kp0)[None], "keypoints1": torch.from_numpy(kp1)[None],
        "matches0": torch.from_numpy(matches0)[None],
        "matching_scores0": torch.from_numpy((matches0 >= 0)
                                             * rng.uniform(0.5, 1, n + extra))[None]}
K1, K2 = pair.K1, pair.K2
print(f"LightGlue-style dict: keypoints0 {tuple(pred['keypoints0'].shape)}, keypoints1 "
      f"{tuple(pred['keypoints1'].shape)}, matches0 {tuple(pred['matches0'].shape)} "
      f"({int((matches0 >= 0).sum())} matched)")

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    out = bclfilter.filter_matches(pred, K1, K2, threshold=1.0)
    m0 = out["matches0"]
    print(f"filter_matches -> dict, matches0 {type(m0).__name__} {tuple(m0.shape)}: "
          f"{int((m0 >= 0).sum())} kept")
    kept_idx = torch.nonzero(m0[0] >= 0).squeeze(1).numpy()
    truth = pair.is_inlier[kept_idx[kept_idx < n]].sum()
    print(f"true matches: {int(pair.is_inlier.sum())} of {int((matches0 >= 0).sum())} before, "
          f"{int(truth)} of {len(kept_idx)} kept")
    # the batched torch route: padded (B, N0, 2) coordinates and a validity mask
    p1, p2, valid = matched_keypoints(pred)
    with torch.inference_mode():
        res = bclfilter.find_essential_torch(p1, p2, torch.from_numpy(K1), torch.from_numpy(K2),
                                             mask=valid, refine="magsac")
print(f"find_essential_torch -> E {tuple(res['E'].shape)}, inliers "
      f"{int(res['inliers'].sum())}, backend {res['backend'][0]}")
for w in caught:
    print(f"NOTE: {w.message}")
