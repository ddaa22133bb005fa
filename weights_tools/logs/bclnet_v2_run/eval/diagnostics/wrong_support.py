"""Why the default path (coordinates only) loses Strecha gaps 5-6 entry-P10 3-9: the support of
the wrong model against the ground truth's, and what the extra support is.

For the chosen pairs: inliers (the pipeline's 1 px rule) under the ground-truth E at 1 / 2 / 4
px; the default path's model (pose error, inliers, the network's mean probability on them);
the overlap of its inliers with the ground truth's (2 px); the median displacement x2 - x1 of
the inliers only the returned model has against the ground truth's; and the largest share of
those inliers one homography explains (cv2.findHomography, RANSAC, 2 px), the test of a
dominant-plane explanation. Then, with the keypoint path's ratio test in mind, the median
Lowe ratio of each group.

    OMP_NUM_THREADS=1 python weights_tools/logs/bclnet_v2_run/eval/diagnostics/wrong_support.py \\
        WEIGHTS 24 > wrong_support_NAME.txt
"""
import os
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[5]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
warnings.simplefilter("ignore")
torch.set_num_threads(1)
cv2.setNumThreads(1)
os.environ["BCLFILTER_WEIGHTS"] = sys.argv[1]

import strecha_estimation as se  # noqa: E402

import bclfilter  # noqa: E402
from bclfilter.data.synthetic import essential_from_motion  # noqa: E402
from bclfilter.geometry import pose_error_deg  # noqa: E402
from bclfilter.pipeline import verify  # noqa: E402


def main(weights: str, indices: list[int]) -> None:
    pairs = se.make_pairs([5, 6], "nn")
    print(f"weights {weights}; Strecha gaps 5-6 plain NN")
    for i in indices:
        p = pairs[i]
        x1, x2, _ = se.pts(p)
        K1, K2 = p["K1"], p["K2"]
        h1, h2 = se._normalise(x1, K1), se._normalise(x2, K2)
        f = np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])
        Eg = essential_from_motion(p["R"], p["t"])
        gt = {px: verify(Eg, h1, h2, px / f) for px in (1, 2, 4)}
        E, _, info = bclfilter.find_essential_bcl(x1, x2, K1, cameraMatrix2=K2,
                                                  return_info=True)
        err = max(pose_error_deg(info["R"], info["t"], p["R"], p["t"]))
        inl = verify(E, h1, h2, 1.0 / f)
        prob = info["probabilities"]
        ratios = se._scores(p)
        only = inl & ~gt[2]
        print(f"{i:2d} {p['name']}: N {len(x1)}; ground-truth E inliers at 1 / 2 / 4 px: "
              f"{gt[1].sum()} / {gt[2].sum()} / {gt[4].sum()}")
        print(f"   default path: error {err:.1f} deg, {inl.sum()} inliers (mean network "
              f"probability {prob[inl].mean():.2f}), selection {info.get('selection')}")
        print(f"   shared with the ground truth's 2 px inliers: {(inl & gt[2]).sum()}; "
              f"only the returned model's: {only.sum()}; only the ground truth's: "
              f"{(gt[2] & ~inl).sum()}")
        for name, m in (("only the returned model's", only), ("ground truth's 2 px", gt[2])):
            d = np.median(x2[m] - x1[m], axis=0)
            print(f"   {name}: median displacement ({d[0]:.0f}, {d[1]:.0f}) px, network "
                  f"probability {prob[m].mean():.2f}, median Lowe ratio {np.median(ratios[m]):.2f}")
        for name, m in (("returned model's inliers", inl), ("ground truth's 2 px inliers", gt[2])):
            H, hm = cv2.findHomography(x1[m], x2[m], cv2.RANSAC, 2.0)
            on = 0 if hm is None else int(hm.sum())
            print(f"   one homography (2 px) explains {on} of the {m.sum()} {name}")


if __name__ == "__main__":
    main(sys.argv[1], [int(v) for v in sys.argv[2].split(",")])
