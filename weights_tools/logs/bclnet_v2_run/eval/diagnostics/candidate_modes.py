"""Pose error / inliers / candidates of chosen rendered-v1 pairs under each candidate mode
(top max(N/4, 400), top max(N/4, 1000), verified, union, all), TOP_VERIFIED = 0.

    python candidate_modes.py rendered-v1 29,170,175,22,89 v1 STEP2550.pt
"""
import sys, numpy as np, torch, warnings
warnings.simplefilter("ignore"); torch.set_num_threads(1)
import cv2; cv2.setNumThreads(1)
from bclfilter.suites import load_suite
from bclfilter.weights import load_model
import bclfilter.pipeline as P
P.TOP_VERIFIED = 0.0
from bclfilter.geometry import pose_error_deg
suite = load_suite(sys.argv[1]); idx = [int(i) for i in sys.argv[2].split(",")]
ws = sys.argv[3:]
pairs = [p for p in suite if p.index in idx]
models = {w: load_model(w) for w in ws}
for p in pairs:
    x = np.asarray(p.xs, np.float64); gt = np.asarray(p.ys) < 1e-4
    th = float(p.threshold_normalised(1.0)); focal = 1.0 / th
    for w, m in models.items():
        out = []
        for mode in ("top", "verified", "union", "all"):
            for tm in (400, 1000):
                if mode != "top" and tm != 400: continue
                P.TOP_MIN = tm
                r = P.estimate_normalized(m, x[:, :2], x[:, 2:], th, refine="POSELIB", prob=0.999, max_iters=10000, device="cpu", focal=focal, candidates=mode)
                e = max(pose_error_deg(r.R, r.t, p.R, p.t)) if r.R is not None else float('nan')
                out.append(f"{mode}{tm if mode=='top' else ''}:{e:.2f}/{int(r.inliers.sum())}/{len(r.candidates)}")
        P.TOP_MIN = 400
        print(f"#{p.index} {w[-12:]}", " ".join(out), flush=True)
