"""RANSAC vs USAC_MAGSAC vs BCLNet (network only, + MAGSAC, + PROSAC) on generated pairs.

Every pair has an exact ground-truth pose and inlier labels (bclfilter.bench.synthetic), so
this script is also how the refinement choices of bclfilter.pipeline.core are measured: re-run it
with trained weights (--weights FILE or $BCLFILTER_WEIGHTS) and more pairs, e.g.

    python examples/compare_baselines.py --pairs 200 --n 2000 --weights best.pt

All methods share one rule for the reported inliers (squared Sampson distance <= (threshold /
f)^2 over all points, the same test OpenCV's RANSAC uses), and the pose comes from
cv2.recoverPose on those inliers. Without trained weights the BCLNet rows are the USAC_MAGSAC
fallback (said below the table); --random-weights runs the untrained network instead.
"""

import argparse
import time
import warnings

import numpy as np
import torch

from bclfilter.bench.metrics import summarize
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
from bclfilter.geometry import pose_error_deg, recover_pose
from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.pipeline import estimate_normalized_batch, verify
from bclfilter.robust import get_backend
from bclfilter.weights import WeightsError, load_model

NETWORK_METHODS = {  # label: (refine, candidates)
    "BCLNet only": (None, "auto"),
    "BCLNet+MAGSAC (verified)": ("USAC_MAGSAC", "verified"),
    "BCLNet+MAGSAC (kept N/4)": ("USAC_MAGSAC", "kept"),
    "BCLNet+MAGSAC (union)": ("USAC_MAGSAC", "union"),
    "BCLNet+PROSAC (ordered)": ("USAC_PROSAC", "all"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--n", type=int, default=1000, help="correspondences per pair")
    ap.add_argument("--inlier-ratio", type=float, default=None,
                    help="fixed inlier ratio (default: the generator's 2-80%% range)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--threshold", type=float, default=1.0, help="pixels")
    ap.add_argument("--max-iters", type=int, default=10000)
    ap.add_argument("--weights", help="BCLNet weights (default: shipped / $BCLFILTER_WEIGHTS)")
    ap.add_argument("--random-weights", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    note = None
    if args.random_weights:
        torch.manual_seed(0)
        model, note = BCLNet(BCLNetConfig()).eval(), "RANDOM WEIGHTS: BCLNet rows are meaningless"
    else:
        try:
            model = load_model(args.weights)
        except WeightsError as exc:
            if args.weights:
                raise
            model, note = None, (f"NO TRAINED WEIGHTS ({exc}): every BCLNet row is the "
                                 f"USAC_MAGSAC fallback")

    cfg = {"n_points": args.n}
    if args.inlier_ratio is not None:
        cfg["inlier_ratio"] = args.inlier_ratio
    pairs = generate_pairs(args.seed, args.pairs, SyntheticConfig.from_dict(cfg))
    xs = [(p.xs[:, :2].astype(np.float64), p.xs[:, 2:].astype(np.float64)) for p in pairs]
    thr = [args.threshold / np.mean([p.K1[0, 0], p.K1[1, 1], p.K2[0, 0], p.K2[1, 1]])
           for p in pairs]
    print(f"{len(pairs)} generated pairs, N = {args.n}, inlier ratios "
          f"{min(p.inlier_ratio for p in pairs):.0%}-{max(p.inlier_ratio for p in pairs):.0%}, "
          f"threshold {args.threshold} px, {args.max_iters} iterations")

    outputs = {}  # label: ([(E, inliers)], ms per pair)
    for name in ("RANSAC", "USAC_MAGSAC"):
        backend, res = get_backend(name), []
        t0 = time.perf_counter()
        for (x1, x2), t in zip(xs, thr):
            est = backend.estimate(x1, x2, t, max_iters=args.max_iters)
            E = est.E if est.ok else None
            res.append((E, verify(E, x1, x2, t) if E is not None else np.zeros(len(x1), bool)))
        outputs[f"cv2 {name}"] = (res, (time.perf_counter() - t0) * 1e3 / len(pairs))
    fallbacks = {}
    for label, (refine, cand) in NETWORK_METHODS.items():
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rs = estimate_normalized_batch(model, xs, thr, refine=refine, candidates=cand,
                                           max_iters=args.max_iters, no_model_reason=note)
        outputs[label] = ([(r.E, r.inliers) for r in rs],
                          (time.perf_counter() - t0) * 1e3 / len(pairs))
        fallbacks[label] = sum(r.fallback is not None for r in rs)

    print("\n| method | mAP5 | mAP10 | mAP20 | med err_R | med err_t | P | R | F | ms/pair |"
          " fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for label, (res, ms) in outputs.items():
        records = []
        for p, (x1, x2), (E, inl) in zip(pairs, xs, res):
            if E is None or inl.sum() < 5:
                err = (float("nan"), float("nan"))
            else:
                R, t, _, _ = recover_pose(E, x1, x2, inl)
                err = tuple(float(e) for e in pose_error_deg(R, t, p.R, p.t))
            records.append({"err_R": err[0], "err_t": err[1], "pred_inlier": inl,
                            "gt_inlier": p.is_inlier})
        s = summarize(records)
        print(f"| {label} | {s['mAP5']:.3f} | {s['mAP10']:.3f} | {s['mAP20']:.3f} | "
              f"{s['median_err_R']:.2f} | {s['median_err_t']:.2f} | {s['precision']:.3f} | "
              f"{s['recall']:.3f} | {s['f1']:.3f} | {ms:.0f} | {fallbacks.get(label, '-')} |")
    print("\nP/R/F against the generator's construction labels; mAP as in the BCLNet paper "
          "(bclfilter.bench.metrics.pose_map).")
    if note:
        print(f"NOTE: {note}")


if __name__ == "__main__":
    main()
