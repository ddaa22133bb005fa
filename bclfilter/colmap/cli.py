"""``bclfilter colmap verify`` and ``bclfilter colmap reconstruct`` (bclfilter.colmap)."""

from __future__ import annotations

import argparse
import json
import sys

from bclfilter.colmap._deps import MissingExtraError
from bclfilter.colmap.reconstruct import VERIFICATIONS
from bclfilter.colmap.worker import CLEAN_INLIER_RATIO


def _verify_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--min-inliers", type=int, default=15,
                   help="fewer inliers: the pair is written DEGENERATE (default 15)")
    p.add_argument("--threshold", type=float, default=1.0, help="inlier threshold in pixels")
    p.add_argument("--workers", type=int, default=0,
                   help="local Ray worker processes (0: verify in this process, no Ray)")
    p.add_argument("--ray-address", default=None,
                   help="join this Ray cluster ('auto', 'ray://HOST:10001') instead")
    p.add_argument("--weights", default=None, help="BCLNet weights (default: shipped)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads per worker (default: 1 in Ray workers, torch's own "
                        "in-process)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--clean-inlier-ratio", type=ratio_or_none, default=CLEAN_INLIER_RATIO,
                   help="the clean-input shortcut: PoseLib alone answers a pair whose matches "
                        f"already have this inlier ratio (default {CLEAN_INLIER_RATIO}; "
                        "'none': the network verifies every pair)")


def ratio_or_none(text: str) -> float | None:
    """``--clean-inlier-ratio``'s value: a number, or ``None`` for ``"none"``."""
    if text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1] or 'none', got "
                                         f"{text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bclfilter colmap",
                                     description="bclfilter as COLMAP's geometric verification")
    sub = parser.add_subparsers(dest="command", required=True)
    v = sub.add_parser("verify", help="verify the matched pairs of a COLMAP database")
    v.add_argument("--database", required=True, help="COLMAP database.db (with matches)")
    v.add_argument("--pairs", default=None, help="only these pairs: 'NAME1 NAME2' per line")
    v.add_argument("--resume", action="store_true", help="skip pairs verified already")
    v.add_argument("--uncalibrated", choices=("approx", "fundamental"), default="approx",
                   help="cameras without a prior focal length: bclfilter with COLMAP's guess "
                        "(approx) or cv2 USAC_MAGSAC fundamental matrices")
    v.add_argument("--batch-pairs", type=int, default=16, help="pairs per batch / Ray task")
    _verify_flags(v)
    r = sub.add_parser("reconstruct", help="SIFT, matching, verification, incremental mapping")
    r.add_argument("image_dir")
    r.add_argument("out")
    r.add_argument("--camera-model", default="SIMPLE_RADIAL", help="COLMAP camera model")
    r.add_argument("--camera-params", default=None,
                   help="COLMAP's comma-separated camera parameters (calibrated cameras)")
    r.add_argument("--single-camera", action="store_true", help="one camera for all images")
    r.add_argument("--matcher", choices=("exhaustive", "sequential"), default="exhaustive")
    r.add_argument("--overlap", type=int, default=10, help="sequential matcher's neighbours")
    r.add_argument("--verification", choices=VERIFICATIONS,
                   default="auto",
                   help="auto (default): bclfilter where every camera has a prior focal "
                        "length, else two-pass; bclfilter: one pass, uncalibrated cameras "
                        "with COLMAP's focal guess; two-pass: COLMAP's verification and "
                        "mapping estimate the intrinsics (principal point included) where the "
                        "pairs' focal lengths agree, then bclfilter verifies with them; "
                        "bougnoux: focal lengths pooled from the raw matches' fundamental "
                        "matrices, then bclfilter verifies with them (one mapping); "
                        "colmap: COLMAP's own")
    r.add_argument("--max-image-size", type=int, default=3200)
    r.add_argument("--max-num-features", type=int, default=8192)
    r.add_argument("--num-threads", type=int, default=-1, help="COLMAP's threads (-1: all)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--overwrite", action="store_true", help="replace OUT/database.db")
    _verify_flags(r)
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "verify":
            from bclfilter.colmap.verify import verify_database

            summary = verify_database(
                args.database, min_inliers=args.min_inliers, pairs=args.pairs,
                resume=args.resume, workers=args.workers, ray_address=args.ray_address,
                threshold=args.threshold, uncalibrated=args.uncalibrated, weights=args.weights,
                batch_pairs=args.batch_pairs, threads=args.threads,
                progress=not args.no_progress, clean_inlier_ratio=args.clean_inlier_ratio)
            print(json.dumps(summary, indent=1))
            return 0
        from bclfilter.colmap.reconstruct import reconstruct

        res = reconstruct(
            args.image_dir, args.out, camera_model=args.camera_model,
            camera_params=args.camera_params, single_camera=args.single_camera,
            matcher=args.matcher, verification=args.verification,
            max_image_size=args.max_image_size, max_num_features=args.max_num_features,
            overlap=args.overlap, min_inliers=args.min_inliers, threshold=args.threshold,
            workers=args.workers, ray_address=args.ray_address, weights=args.weights,
            threads=args.threads, num_threads=args.num_threads, seed=args.seed,
            overwrite=args.overwrite, clean_inlier_ratio=args.clean_inlier_ratio,
            progress=not args.no_progress)
    except (MissingExtraError, ValueError, TypeError) as exc:
        print(f"bclfilter colmap: {exc}", file=sys.stderr)
        return 2
    recs = res["reconstructions"]
    models = [{"model": k, "registered_images": r.num_reg_images(),
               "points3D": r.num_points3D(),
               "mean_reprojection_error_px": r.compute_mean_reprojection_error()}
              for k, r in sorted(recs.items())]
    print(json.dumps({"database": str(res["database"]), "sparse": str(res["sparse"]),
                      "models": models, "verify": res["verify"],
                      "verification": res["verification"], "note": res["note"],
                      "intrinsics": res["intrinsics"],
                      "seconds": {k: round(v, 2) for k, v in res["seconds"].items()}},
                     indent=1))
    if not recs:
        print("bclfilter colmap reconstruct: the mapper registered no model", file=sys.stderr)
        return 1
    return 0
