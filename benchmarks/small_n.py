"""Small N: how often the rotation error exceeds 5 degrees on random easy cases, N = 32-99.

Easy cases: ``bclfilter.bench.synthetic`` pairs with N drawn uniformly in [32, 99], inlier
ratio in [0.5, 0.9], noise 0.3-1.0 px (seed 11). Compared on the same pairs: cv2.findEssentialMat
(RANSAC, its default, and USAC_MAGSAC) on pixels, the bclfilter default, and a named method
(``method=cv2.RANSAC``) with the kept N/4 versus all points in the network's order (the
``PipelineConfig.small_n`` switch of ``bclfilter.pipeline``).

    OMP_NUM_THREADS=1 python benchmarks/small_n.py --pairs 200
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None):
    import cv2
    import torch

    import bclfilter
    from bclfilter.bench.synthetic import SyntheticConfig, generate_pair, pair_rng
    from bclfilter.geometry import rotation_error_deg
    from bclfilter.pipeline import PipelineConfig

    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=200)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    warnings.simplefilter("ignore")
    model = bclfilter.load_model()
    rows = {k: [] for k in ("cv2 RANSAC", "cv2 USAC_MAGSAC", "bclfilter default",
                            "RANSAC named, kept N/4", "RANSAC named, all in order")}
    ns = []
    for i in range(args.pairs):
        rng = pair_rng(11, i)
        n = int(rng.integers(32, 100))
        cfg = SyntheticConfig(n_points=n, inlier_ratio_range=(0.5, 0.9),
                              noise_px_range=(0.3, 1.0))
        p = generate_pair(rng, cfg)
        ns.append(n)
        K1, K2 = p.K1, p.K2

        def rot(R):
            return 180.0 if R is None else float(rotation_error_deg(R, p.R))

        for key, flag in (("cv2 RANSAC", cv2.RANSAC), ("cv2 USAC_MAGSAC", cv2.USAC_MAGSAC)):
            h1 = cv2.undistortPoints(p.kp1.reshape(-1, 1, 2), K1, None).reshape(-1, 2)
            h2 = cv2.undistortPoints(p.kp2.reshape(-1, 1, 2), K2, None).reshape(-1, 2)
            f = np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])
            try:
                E, mask = cv2.findEssentialMat(h1 * f, h2 * f, np.diag([f, f, 1.0]), flag,
                                               0.999, 1.0)
                _, R, _, _ = cv2.recoverPose(E[:3], h1 * f, h2 * f, np.diag([f, f, 1.0]),
                                             mask=mask)
            except (cv2.error, TypeError):
                R = None
            rows[key].append(rot(R))
        for key, kw, small in (("bclfilter default", {}, PipelineConfig().small_n),
                               ("RANSAC named, kept N/4", {"method": cv2.RANSAC}, 0),
                               ("RANSAC named, all in order", {"method": cv2.RANSAC}, 10**9)):
            filt = bclfilter.BCLFilter(model, config=PipelineConfig(small_n=small))
            E, mask, info = filt.find_essential(p.kp1, p.kp2, K1, K2, return_info=True, **kw)
            R = info.get("R")
            if R is None and E is not None:
                h1 = cv2.undistortPoints(p.kp1.reshape(-1, 1, 2), K1, None).reshape(-1, 2)
                h2 = cv2.undistortPoints(p.kp2.reshape(-1, 1, 2), K2, None).reshape(-1, 2)
                _, R, _, _ = cv2.recoverPose(E, h1, h2, np.eye(3), mask=mask)
            rows[key].append(rot(R))
    ns = np.array(ns)
    print(f"{args.pairs} random easy pairs, N 32-99 (mean {ns.mean():.0f}); share with rotation "
          f"error > 5 deg (N 32-63 | 64-99 | all):")
    for k, v in rows.items():
        v = np.array(v)
        parts = [100 * np.mean(v[m] > 5) for m in (ns < 64, ns >= 64, ns > 0)]
        print(f"  {k:28s} {parts[0]:5.1f} | {parts[1]:5.1f} | {parts[2]:5.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
