"""Structure from motion on Strecha scenes: COLMAP's own verification vs bclfilter's.

    python benchmarks/colmap_eval.py --root bclfilter/assets/strecha --out-md mini.md
    python benchmarks/colmap_eval.py --root benchmarks/data/strecha --out-md full.md

For every scene folder (images + ``cameras.json``: per image ``K``, ``R``, ``t`` with
``X_cam = R X_world + t``, OpenCV pixel-centre convention) and each verification, runs
``bclfilter.colmap.reconstruct`` (exhaustive SIFT matching, one PINHOLE camera per scene) and
reports for the largest model: registered images, mean reprojection error (px), 3D points, and
the camera-centre error after a least-squares similarity alignment of ALL registered centres to
the ground-truth centres ``-R^T t`` (``pycolmap.estimate_sim3d``; no RANSAC, so no image is left
out of the error), in the ground truth's units (metres).

Verifications: ``colmap``, ``bclfilter`` (one pass), ``auto`` (the default of
``reconstruct``), ``two-pass`` (COLMAP's pass estimates the intrinsics, then bclfilter's) and
``two-pass-fixed`` (``two-pass`` whose second mapping keeps those intrinsics fixed),
``two-pass-nopp`` (``two-pass`` whose first mapping keeps the principal point at the image
centre), ``bougnoux`` and ``colmap-pp`` (COLMAP's own, its mapper estimating the principal
point). The
table also gives the largest model's mean focal length over the true one and the wall time
of the whole reconstruction.

``--calibration gt`` gives COLMAP the ground-truth intrinsics (shifted by +0.5 px to COLMAP's
convention) as prior; ``--calibration none`` lets COLMAP guess (SIMPLE_RADIAL, focal
1.2 x max side, no prior: bclfilter's "approx" path); ``--calibration pp`` (a diagnostic)
gives the true principal point with that focal guess as the prior.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def scene_cameras(folder: Path) -> dict:
    cams = json.loads((folder / "cameras.json").read_text())["cameras"]
    return {name: {k: np.asarray(v, np.float64) if k in ("K", "R", "t") else v
                   for k, v in c.items()} for name, c in cams.items()}


def centre_errors(rec, cams: dict) -> dict:
    """Similarity-align the registered centres to the ground truth; errors per image."""
    import pycolmap

    names, est, gt = [], [], []
    for image in rec.images.values():
        if not image.has_pose or image.name not in cams:
            continue
        c = cams[image.name]
        names.append(image.name)
        est.append(np.asarray(image.projection_center()).reshape(3))
        gt.append(-c["R"].T @ c["t"].reshape(3))
    if len(names) < 3:
        return {"aligned": len(names), "mean_m": float("nan"), "max_m": float("nan")}
    sim = pycolmap.estimate_sim3d(np.array(est), np.array(gt))
    if sim is None:
        return {"aligned": len(names), "mean_m": float("nan"), "max_m": float("nan")}
    err = np.linalg.norm(sim * np.array(est) - np.array(gt), axis=1)
    return {"aligned": len(names), "mean_m": float(err.mean()), "max_m": float(err.max()),
            "median_m": float(np.median(err))}


def run_scene(folder: Path, verification: str, calibration: str, work: Path, args) -> dict:
    from bclfilter.colmap import reconstruct

    cams = scene_cameras(folder)
    images = work / "images"
    images.mkdir(parents=True, exist_ok=True)
    for name in cams:  # only the photos (the folder also holds cameras.json)
        link = images / name
        if not link.exists():
            os.symlink((folder / name).resolve(), link)
    kw = {}
    if calibration == "gt":
        K = next(iter(cams.values()))["K"]
        if any(np.abs(c["K"] - K).max() > 1e-6 for c in cams.values()):
            raise SystemExit(f"{folder}: images have different K; one camera is assumed")
        kw = {"camera_model": "PINHOLE", "single_camera": True,
              "camera_params": f"{K[0, 0]},{K[1, 1]},{K[0, 2] + 0.5},{K[1, 2] + 0.5}"}
    elif calibration == "pp":  # a diagnostic: true principal point, focal still guessed
        K = next(iter(cams.values()))["K"]
        side = max(next(iter(cams.values()))["width"], next(iter(cams.values()))["height"])
        kw = {"camera_model": "SIMPLE_RADIAL", "single_camera": True,
              "camera_params": f"{1.2 * side},{K[0, 2] + 0.5},{K[1, 2] + 0.5},0"}
    else:
        kw = {"camera_model": args.camera_model, "single_camera": True}
    if verification == "two-pass-fixed":  # the second mapping keeps the intrinsics fixed
        from bclfilter.colmap.reconstruct import AutoConfig

        kw["auto"] = AutoConfig(refine_intrinsics=False)
    if verification == "colmap-pp":  # COLMAP's own, its mapper estimating the principal point
        kw["refine_principal_point"] = True
    if verification == "two-pass-nopp":  # the first pass keeps the principal point fixed
        from bclfilter.colmap.reconstruct import AutoConfig

        kw["auto"] = AutoConfig(refine_principal_point=False)
    t = time.perf_counter()
    res = reconstruct(images, work / f"out_{verification}",
                      verification="two-pass" if verification.startswith("two-pass")
                      else "colmap" if verification == "colmap-pp" else verification,
                      num_threads=args.threads, seed=args.seed, threshold=args.threshold,
                      progress=False, overwrite=True,
                      clean_inlier_ratio=args.clean_inlier_ratio, **kw)
    total = time.perf_counter() - t
    recs = res["reconstructions"]
    row = {"scene": folder.name, "verification": verification, "calibration": calibration,
           "images": len(cams), "models": len(recs), "seconds": round(total, 1),
           "verify": res["verify"]}
    if not recs:
        return {**row, "registered": 0, "points3D": 0, "reproj_px": float("nan"),
                "centre": {"aligned": 0, "mean_m": float("nan"), "max_m": float("nan")}}
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    row["seconds_parts"] = {k: round(v, 1) for k, v in res["seconds"].items()}
    row["ran"] = res.get("verification", verification)
    focal_gt = float(next(iter(cams.values()))["K"][0, 0])
    row["focal_ratio"] = float(np.mean([c.mean_focal_length() for c in rec.cameras.values()])
                               / focal_gt)
    return {**row, "registered": rec.num_reg_images(), "points3D": rec.num_points3D(),
            "reproj_px": rec.compute_mean_reprojection_error(),
            "centre": centre_errors(rec, cams)}


def weights_record() -> dict:
    """Which BCLNet weights the ``bclfilter`` verification runs with (the default, or
    ``$BCLFILTER_WEIGHTS``): file name and the tensors' SHA-256 from its metadata (None for a
    file without one, such as a converted official checkpoint)."""
    from bclfilter.weights import default_weights_path, load_state_dict

    path = default_weights_path()
    _, meta = load_state_dict(path)
    return {"file": path.name, "sha256": meta.get("sha256")}


def table(rows: list[dict]) -> str:
    out = ["| scene | verification | registered | models | mean reproj. error (px) | 3D points "
           "| centre error median / mean / max (m) | focal / true | seconds |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c = r["centre"]
        out.append(f"| {r['scene']} | {r['verification']} | {r['registered']} / {r['images']} "
                   f"| {r['models']} | {r['reproj_px']:.3f} | {r['points3D']} "
                   f"| {c.get('median_m', float('nan')):.4f} / {c['mean_m']:.4f} / "
                   f"{c['max_m']:.4f} | {r.get('focal_ratio', float('nan')):.3f} "
                   f"| {r['seconds']} |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", required=True, help="folder of scene folders")
    p.add_argument("--scenes", default="fountain-P11,Herz-Jesus-P8,entry-P10")
    p.add_argument("--verifications", default="colmap,bclfilter")
    p.add_argument("--calibration", choices=("gt", "none", "pp"), default="gt",
                   help="pp: the true principal point with COLMAP's focal guess as the "
                        "prior (a diagnostic)")
    from bclfilter.colmap.cli import ratio_or_none
    from bclfilter.colmap.worker import CLEAN_INLIER_RATIO

    p.add_argument("--clean-inlier-ratio", default=CLEAN_INLIER_RATIO, type=ratio_or_none,
                   help="bclfilter's clean-input shortcut in the verification ('none': off)")
    p.add_argument("--camera-model", default="SIMPLE_RADIAL",
                   help="COLMAP's model for --calibration none")
    p.add_argument("--threshold", type=float, default=1.0, help="bclfilter's, pixels")
    p.add_argument("--threads", type=int, default=1, help="COLMAP threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work", default=None, help="keep the COLMAP projects here")
    p.add_argument("--json", default=None)
    p.add_argument("--out-md", default=None)
    args = p.parse_args(argv)
    root = Path(args.root)
    work_root = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="colmap_eval_"))
    rows = []
    learned = {"bclfilter", "auto", "two-pass", "two-pass-fixed", "two-pass-nopp",
               "bougnoux"} & set(
        args.verifications.split(","))
    weights = weights_record() if learned else None
    for scene in args.scenes.split(","):
        for verification in args.verifications.split(","):
            row = run_scene(root / scene, verification, args.calibration,
                            work_root / scene, args)
            if verification in learned:
                row["weights"] = weights
            rows.append(row)
            print(json.dumps(row, default=float), file=sys.stderr, flush=True)
    md = table(rows)
    print(md)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    if args.out_md:
        cmd = f"python benchmarks/colmap_eval.py {' '.join(argv or sys.argv[1:])}"
        note = f"\n\nbclfilter weights: `{weights['file']}` (SHA-256 {weights['sha256']})" \
            if weights else ""
        Path(args.out_md).write_text(f"`{cmd}`{note}\n\n{md}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
