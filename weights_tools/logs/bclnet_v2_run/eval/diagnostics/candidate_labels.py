"""synthetic-v1 10 % bucket, chosen pairs: label bands of the PoseLib candidates (ys < 1e-6,
1e-5, 1e-4, near-miss 1e-4..1e-3), their spread, and a rerun (PoseLib determinism),
TOP_VERIFIED = 0, for v1 and STEP2550.pt.

    python candidate_labels.py 18,40,67,26,85,25,60 STEP2550.pt
"""
import sys, numpy as np, torch, warnings
warnings.simplefilter("ignore"); torch.set_num_threads(1)
import cv2; cv2.setNumThreads(1)
from bclfilter.suites import load_suite
from bclfilter.weights import load_model
import bclfilter.pipeline as P
P.TOP_VERIFIED = 0.0
from bclfilter.geometry import pose_error_deg
suite = load_suite("synthetic-v1"); idx = [int(i) for i in sys.argv[1].split(",")]
pairs = [p for p in suite if p.bucket == "10%"]
models = {w: load_model(w) for w in ("v1", sys.argv[2])}
for i in idx:
    p = pairs[i]
    x = np.asarray(p.xs, np.float64); ys = np.asarray(p.ys)
    th = float(p.threshold_normalised(1.0)); focal = 1.0 / th
    for w, m in models.items():
        r = P.estimate_normalized(m, x[:, :2], x[:, 2:], th, refine="POSELIB", prob=0.999, max_iters=10000, device="cpu", focal=focal)
        r2 = P.estimate_normalized(m, x[:, :2], x[:, 2:], th, refine="POSELIB", prob=0.999, max_iters=10000, device="cpu", focal=focal)
        e = max(pose_error_deg(r.R, r.t, p.R, p.t)); e2 = max(pose_error_deg(r2.R, r2.t, p.R, p.t))
        c = r.candidates; yc = ys[c]
        sp = np.std(x[c, :2], 0).mean() / np.std(x[:, :2], 0).mean()
        spin = np.std(x[c][yc<1e-4, :2], 0).mean() / np.std(x[ys<1e-4, :2], 0).mean()
        print(f"#{i} {w[-8:]} err {e:.2f} rerun {e2:.2f} cand {len(c)} <1e-6 {np.mean(yc<1e-6):.2f} <1e-5 {np.mean(yc<1e-5):.2f} <1e-4 {np.mean(yc<1e-4):.2f} 1e-4..1e-3 {np.mean((yc>=1e-4)&(yc<1e-3)):.2f} spread {sp:.2f} inlier-spread {spin:.2f} | all inl<1e-4 {np.sum(ys<1e-4)} cand inl {np.sum(yc<1e-4)} of them", flush=True)
