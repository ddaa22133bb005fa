"""The ``bclfilter`` command line.

    bclfilter demo        run BCLNet on a generated two-view pair with exact ground truth and
                          compare it with OpenCV's USAC_MAGSAC
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from .data.synthetic import SyntheticConfig, generate_pairs
    from .evaluation import network_only_pose
    from .geometry import pose_error_deg, recover_pose
    from .metrics import classification_prf
    from .model import BCLNet, BCLNetConfig

    torch.set_num_threads(args.threads)
    pair = generate_pairs(args.seed, 1, SyntheticConfig.from_dict(
        {"n_points": args.n, "inlier_ratio": args.inlier_ratio}))[0]
    gt = pair.ys < 1e-4
    print(f"pair: seed {args.seed}, N = {len(pair.xs)}, ground-truth inliers "
          f"{gt.sum()} ({gt.mean():.0%})")

    torch.manual_seed(0)
    model = BCLNet(BCLNetConfig()).eval()
    print("weights: RANDOM (no trained weights are shipped yet) - the network's output "
          "below is not meaningful as a filter")
    t = time.perf_counter()
    with torch.no_grad():
        out = model(torch.as_tensor(pair.xs, dtype=torch.float32)[None])
    ms_net = (time.perf_counter() - t) * 1e3
    res = out.residuals[0].double().numpy()
    R, tr = network_only_pose(out.E_hat[0].double().numpy(), pair.xs.astype(np.float64), res)
    net_err = pose_error_deg(R, tr, pair.R, pair.t)
    p, r, f = classification_prf(res < 1e-4, gt)

    t = time.perf_counter()
    x1, x2 = pair.xs[:, :2].astype(np.float64), pair.xs[:, 2:].astype(np.float64)
    E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), method=cv2.USAC_MAGSAC, prob=0.999,
                                   threshold=1e-3)
    ms_cv = (time.perf_counter() - t) * 1e3
    if E is None or E.shape != (3, 3):
        cv_err, cv_prf = (180.0, 90.0), (0.0, 0.0, 0.0)
    else:
        Rm, tm, _, _ = recover_pose(E, x1, x2, mask.ravel() > 0)
        cv_err = pose_error_deg(Rm, tm, pair.R, pair.t)
        cv_prf = classification_prf(mask.ravel() > 0, gt)

    print()
    print("| method | err_R (deg) | err_t (deg) | precision | recall | F | ms |")
    print("|---|---|---|---|---|---|---|")
    print(f"| BCLNet (random weights) | {net_err[0]:.2f} | {net_err[1]:.2f} | {p:.3f} | "
          f"{r:.3f} | {f:.3f} | {ms_net:.0f} |")
    print(f"| cv2 USAC_MAGSAC | {cv_err[0]:.2f} | {cv_err[1]:.2f} | {cv_prf[0]:.3f} | "
          f"{cv_prf[1]:.3f} | {cv_prf[2]:.3f} | {ms_cv:.0f} |")
    print(f"\nBCLNet kept {out.kept[1].shape[1]} of {len(pair.xs)} points for its eight-point; "
          f"full-size verification calls {int((res < 1e-4).sum())} inliers.")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bclfilter", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="BCLNet vs USAC_MAGSAC on a generated pair")
    demo.add_argument("--seed", type=int, default=7)
    demo.add_argument("--n", type=int, default=2000, help="correspondences")
    demo.add_argument("--inlier-ratio", type=float, default=0.2)
    demo.add_argument("--threads", type=int, default=2)
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
