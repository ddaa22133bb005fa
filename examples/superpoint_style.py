"""Keypoint / descriptor arrays (as SuperPoint, DISK, ALIKED give them) through filter_matches.

No network features here: a generated pair (bclfilter.bench.synthetic) supplies keypoints with
a ground truth, each correspondence gets a random 256-D descriptor shared by both images (plus
noise), and unmatched distractor keypoints get descriptors of their own. Mutual nearest
neighbours give an (M, 2) index array; filter_matches keeps the geometric ones and returns an
index array again.

    python examples/superpoint_style.py
"""

import warnings

import numpy as np
import torch

import bclfilter
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs

torch.set_num_threads(1)
rng = np.random.default_rng(0)
pair = generate_pairs(11, 1, SyntheticConfig.from_dict({"n_points": 1000,
                                                        "inlier_ratio": 0.3}))[0]
n, extra, dim = pair.n, 300, 256


def unit(a):
    return (a / np.linalg.norm(a, axis=1, keepdims=True)).astype(np.float32)


# image 1: the N correspondences' keypoints, then distractors; image 2: the same, shuffled
base = unit(rng.normal(size=(n, dim)))
w1, h1 = pair.size1
w2, h2 = pair.size2
kpts1 = np.vstack([pair.kp1, rng.uniform([0, 0], [w1 - 1, h1 - 1], (extra, 2))])
desc1 = unit(np.vstack([base + 0.05 * rng.normal(size=(n, dim)), rng.normal(size=(extra, dim))]))
perm = rng.permutation(n + extra)  # image-2 index of each unshuffled row
kpts2 = np.empty((n + extra, 2))
desc2 = np.empty((n + extra, dim), np.float32)
kpts2[perm] = np.vstack([pair.kp2, rng.uniform([0, 0], [w2 - 1, h2 - 1], (extra, 2))])
desc2[perm] = unit(np.vstack([base + 0.05 * rng.normal(size=(n, dim)),
                              rng.normal(size=(extra, dim))]))

# mutual nearest neighbours -> (M, 2) int64 [idx1, idx2]
sim = desc1 @ desc2.T
nn12, nn21 = sim.argmax(1), sim.argmax(0)
i1 = np.flatnonzero(nn21[nn12] == np.arange(len(nn12)))
matches = np.stack([i1, nn12[i1]], axis=1)
print(f"keypoints {len(kpts1)} / {len(kpts2)}, descriptors {desc1.shape} {desc1.dtype}; "
      f"{len(matches)} mutual nearest-neighbour matches, index array {matches.dtype} "
      f"{matches.shape}")

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    kept, info = bclfilter.filter_matches(kpts1, kpts2, matches, pair.K1, pair.K2,
                                          threshold=1.0, return_info=True)
print(f"filter_matches -> {type(kept).__name__} {kept.dtype} {kept.shape}; backend "
      f"{info['backend']}")


def is_true(m):
    """Ground truth of index pairs: a construction inlier matched to its own partner."""
    ok = (m[:, 0] < n) & (perm[np.minimum(m[:, 0], n - 1)] == m[:, 1])
    return ok & pair.is_inlier[np.minimum(m[:, 0], n - 1)]


gt_in, gt_kept = is_true(matches), is_true(kept)
print(f"true matches: {int(gt_in.sum())} of {len(matches)} before, {int(gt_kept.sum())} of "
      f"{len(kept)} kept (precision {gt_kept.mean():.1%} vs {gt_in.mean():.1%}, recall "
      f"{gt_kept.sum() / max(1, gt_in.sum()):.1%})")
if info["fallback"]:
    print(f"fallback: {info['fallback']}")
for w in caught:
    print(f"NOTE: {w.message}")
