"""PoseLib on nested best-ranked subsets of Strecha gaps 5-6 pairs (plain NN), the analysis
behind the pipeline's narrower guided runs (``NARROW_DIVISORS``, bclfilter/pipeline.py).

For each pair: the pose error (max of rotation, translation direction, degrees) and the inliers
over all points (the pipeline's 1 px rule) of PoseLib's LO-RANSAC (10,000 iterations) on the
top 125 / 250 / 500 / 1000 / 2000 points of the network's ranking.

    OMP_NUM_THREADS=1 python weights_tools/logs/bclnet_v2_run/eval/diagnostics/narrow_subsets.py \\
        WEIGHTS 5,9,10,24 > narrow_subsets_NAME.txt
"""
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

import strecha_estimation as se  # noqa: E402

from bclfilter.estimators import get_backend  # noqa: E402
from bclfilter.geometry import pose_error_deg  # noqa: E402
from bclfilter.pipeline import verify  # noqa: E402
from bclfilter.weights import load_model  # noqa: E402


def main(weights: str, indices: list[int]) -> None:
    pairs = se.make_pairs([5, 6], "nn")
    model = load_model(weights).eval()
    print(f"weights {weights}; Strecha gaps 5-6 plain NN, pair index: per top-k, error / inliers")
    for i in indices:
        p = pairs[i]
        x1, x2, _ = se.pts(p)
        K1, K2 = p["K1"], p["K2"]
        h1, h2 = se._normalise(x1, K1), se._normalise(x2, K2)
        f = np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])
        with torch.no_grad():
            scores = model(torch.from_numpy(np.c_[h1, h2][None]).float()).scores[0].double()
        order = np.argsort(-scores.numpy(), kind="stable")
        row = []
        for k in (125, 250, 500, 1000, 2000):
            c = order[:k]
            est = get_backend("POSELIB", focal=f).estimate(h1[c], h2[c], 1.0 / f,
                                                           max_iters=10000)
            err = max(pose_error_deg(est.R, est.t, p["R"], p["t"])) if est.ok else 180.0
            inl = int(verify(est.E, h1, h2, 1.0 / f).sum()) if est.ok else 0
            row.append(f"top {k}: {err:5.1f} deg {inl:3d}")
        print(f"{i:2d} {p['name']:18s} " + " | ".join(row), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [int(v) for v in sys.argv[2].split(",")])
