"""Per pair of one suite bucket: pose error, precision of the kept N/4 and of the PoseLib
candidates, final inliers, for several weights files. Pinned to the rule measured in
docs/failure_analysis.md (TOP_VERIFIED = 0: top max(N/4, 400)).

    python per_pair_candidates.py rendered-v1 ">=30%" v1 STEP2550.pt
"""
import sys, numpy as np, torch, warnings
warnings.simplefilter("ignore")
torch.set_num_threads(1)
import cv2; cv2.setNumThreads(1)
from bclfilter.suites import load_suite
from bclfilter.weights import load_model
import bclfilter.pipeline as P
P.TOP_VERIFIED = 0.0
from bclfilter.pipeline import estimate_normalized
from bclfilter.geometry import pose_error_deg
suite_name, bucket = sys.argv[1], sys.argv[2]
ws = sys.argv[3:]
suite = load_suite(suite_name)
pairs = [p for p in suite if p.bucket == bucket]
models = {w: load_model(w) for w in ws}
print(len(pairs), "pairs in", bucket)
for p in pairs:
    x = np.asarray(p.xs, np.float64); gt = np.asarray(p.ys) < 1e-4
    th = float(p.threshold_normalised(1.0)); focal = 1.0 / th
    line = [f"#{p.index} inl {gt.mean():.2f} N {len(x)}"]
    for w, m in models.items():
        r = estimate_normalized(m, x[:, :2], x[:, 2:], th, refine="POSELIB", prob=0.999, max_iters=10000, device="cpu", focal=focal)
        if r.R is not None:
            e = max(pose_error_deg(r.R, r.t, p.R, p.t))
        else:
            e = float('nan')
        prec = gt[r.kept].mean() if len(r.kept) else float('nan')
        cand = gt[r.candidates].mean() if len(r.candidates) else float('nan')
        sel = r.selection["kept"] if r.selection else "-"
        line.append(f"| {w[-14:]} err {e:6.2f} kept-prec {prec:.2f} cand {len(r.candidates)} cand-prec {cand:.2f} inl {int(r.inliers.sum())} sel {sel} fb {r.fallback}")
    print(" ".join(line), flush=True)
