"""kornia end to end: SIFT local features and matching in kornia, BCLNet on tensors.

kornia's own (hand-crafted, no downloaded weights) SIFT gives local affine frames (LAFs) and
descriptors for the bundled leuven pair; ``kornia.feature.match_smnn`` matches them. The LAFs
and the ``(M, 2)`` index tensor go straight into ``bclfilter.filter_matches`` (an index tensor
comes back), and ``bclfilter.find_essential_torch`` gives E, the inliers and the pose as
tensors.

    python examples/kornia_pipeline.py
"""

import warnings
from pathlib import Path

import cv2
import kornia.feature as KF
import numpy as np
import torch

import bclfilter

torch.set_num_threads(1)
assets = Path(bclfilter.__file__).parent / "assets" / "leuven"
scale = 0.5  # half resolution keeps this example fast on a CPU


def load(name):
    img = cv2.imread(str(assets / name), cv2.IMREAD_GRAYSCALE)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return torch.from_numpy(img).float()[None, None] / 255.0   # (1, 1, H, W)


K = np.loadtxt(assets / "K.txt").reshape(3, 3)
K[:2] *= scale  # the camera of the resized images (pixel centres ignored at this accuracy)
K_t = torch.from_numpy(K)
sift = KF.SIFTFeature(num_features=800)
with torch.inference_mode():
    lafs1, _, desc1 = sift(load("leuvenA.jpg"))                # (1, N, 2, 3), (1, N, 128)
    lafs2, _, desc2 = sift(load("leuvenB.jpg"))
    dists, idxs = KF.match_smnn(desc1[0], desc2[0], 0.95)      # idxs (M, 2) int64 tensor
print(f"kornia SIFT: LAFs {tuple(lafs1.shape)} / {tuple(lafs2.shape)}, match_smnn -> idxs "
      f"{tuple(idxs.shape)} {idxs.dtype}")

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    kept, info = bclfilter.filter_matches(lafs1.double(), lafs2.double(), idxs, K, K,
                                          threshold=1.0, return_info=True)
    print(f"filter_matches -> {type(kept).__name__} {tuple(kept.shape)} {kept.dtype}; "
          f"backend {info['backend']}")
    # the torch API: matched coordinates (B, M, 2), K (3, 3); tensors back
    c1, c2 = KF.get_laf_center(lafs1)[0], KF.get_laf_center(lafs2)[0]
    p1, p2 = c1[idxs[:, 0]].double(), c2[idxs[:, 1]].double()
    with torch.inference_mode():
        out = bclfilter.find_essential_torch(p1[None], p2[None], K_t, K_t, refine="magsac")
print(f"find_essential_torch -> E {tuple(out['E'].shape)}, inliers {int(out['inliers'].sum())}"
      f" / {len(idxs)}, R {tuple(out['R'].shape)}, backend {out['backend'][0]}")
if info["fallback"]:
    print(f"fallback: {info['fallback']}")
for w in caught:
    print(f"NOTE: {w.message}")
