"""The ``bclfilter`` command line.

    bclfilter demo                 BCLNet (+ refinement) vs cv2 USAC_MAGSAC on the bundled leuven
                                   pair (SIFT, nearest-neighbour matches; --features,
                                   --matcher); writes demo.png
    bclfilter match IMG1 IMG2      filter the matches of two images; JSON to stdout or --json
    bclfilter bench ...            the benchmark (bclfilter.bench.runner)
    bclfilter bench --speed ...    the speed benchmark (benchmarks/speed.py, source checkout)
    bclfilter export --format onnx|torchscript --out FILE   export the network (bclfilter.export)

Messages for people go to stderr, so ``bclfilter match ... > out.json`` stays clean JSON.
A user error (bad flag value, unreadable file, bad input data) ends with one line
``bclfilter: error: ...`` on stderr and exit status 2, checked before the computation where
it can be; ``BCLFILTER_DEBUG=1`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ASSETS = Path(__file__).parent / "assets" / "leuven"
_REFINE_CHOICES = ("magsac", "prosac", "ransac", "lmeds", "poselib", "none")
_FEATURE_NAMES = {"sift": "SIFT", "orb": "ORB", "disk": "DISK", "aliked": "ALIKED"}
_MATCHER_NAMES = {"nn": "nearest-neighbour", "ratio": "ratio-test",
                  "mutual": "mutual nearest-neighbour", "lightglue": "LightGlue"}


def _say(*parts) -> None:
    sys.stdout.flush()  # keep the order of stdout and stderr lines in a terminal
    print(*parts, file=sys.stderr, flush=True)


def _banner(text: str) -> None:
    line = "!" * min(96, max(40, len(text) + 8))
    _say(f"\n{line}\n!!! {text}\n{line}\n")


# ----------------------------------------------------------------------------------------------
# shared pieces
# ----------------------------------------------------------------------------------------------


def _make_filter(args):
    """A BCLFilter per --weights / --random-weights, and a label for tables."""
    import torch

    from bclfilter.api.core import BCLFilter
    from bclfilter.model import BCLNet, BCLNetConfig

    refine = None if args.refine == "none" else args.refine
    if args.random_weights:
        torch.manual_seed(args.seed)
        model = BCLNet(BCLNetConfig()).eval()
        filt = BCLFilter(model, device=args.device, refine=refine)
        _banner("RANDOM WEIGHTS (--random-weights): the network is untrained; its output is "
                "NOT a meaningful filter")
        return filt, "BCLNet[RANDOM WEIGHTS]"
    if args.weights:
        filt = BCLFilter(weights=args.weights, device=args.device, refine=refine)
    else:
        filt = BCLFilter(device=args.device, refine=refine)
    if filt.model is None:
        _banner(f"NO TRAINED WEIGHTS: {filt.no_model_reason}. The 'BCLNet' rows below are "
                f"the classical estimator alone (fallback), not the network. Pass --weights "
                f"FILE, set $BCLFILTER_WEIGHTS, or --random-weights to run the untrained "
                f"network.")
        return filt, "bclfilter[FALLBACK, no weights]"
    return filt, "BCLNet"


def _label(base: str, refine) -> str:
    return base if base.startswith("bclfilter[") else f"{base}+{refine}" if refine else base


def _feature_matches(img1, img2, features: str, matcher: str, n_features: int):
    """Keypoints ``(K_i, 2)``, matches ``(M, 2)`` and the matcher's scores ``(M,)``
    (:func:`bclfilter.features.match_images`). The default, SIFT + ``nn``, is the paper's
    protocol: every keypoint of image 1 with its nearest neighbour in image 2, no ratio test."""
    from bclfilter.features import match_images

    f1, f2, m = match_images(img1, img2, features, matcher, n_features)
    return f1.keypoints, f2.keypoints, m.pairs, m.scores


def _check_matching(features: str, matcher: str) -> None:
    """A bad --features / --matcher pair, or a missing 'learned' extra, before any work."""
    from bclfilter.features.extract import LEARNED_EXTRACTORS, require_learned
    from bclfilter.features.match import check_combination

    try:
        check_combination(features, matcher)
    except ValueError as exc:
        raise SystemExit(f"bclfilter: --features {features} --matcher {matcher}: {exc}") from None
    if features in LEARNED_EXTRACTORS:
        require_learned(features)
    if matcher == "lightglue":
        require_learned("lightglue", features)


def _np_matches(kp1, kp2, d1, d2, norm=None):
    import cv2

    if norm is None:
        norm = cv2.NORM_HAMMING if np.asarray(d1).dtype == np.uint8 else cv2.NORM_L2
    if norm == cv2.NORM_L2:
        d1, d2 = np.asarray(d1, np.float32), np.asarray(d2, np.float32)
    matches = cv2.BFMatcher(norm).match(d1, d2)
    idx = np.array([[m.queryIdx, m.trainIdx] for m in matches], np.int64).reshape(-1, 2)
    return kp1, kp2, idx


def _read_image(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SystemExit(f"bclfilter: could not read an image from {path}")
    return img


def _sampson_px(E, p1, p2, K1, K2):
    """Sampson distances in pixels (``sqrt`` of the normalized squared distance times f)."""
    from bclfilter.api.checks import mean_focal, normalize_pixels
    from bclfilter.pipeline.acceptance import sampson_squared

    d = sampson_squared(E, normalize_pixels(p1, K1, None), normalize_pixels(p2, K2, None))
    return np.sqrt(d) * mean_focal(K1, K2)


def _pose(E, p1, p2, K, mask):
    import cv2

    if E is None or int(mask.sum()) < 5:
        return None, None
    _, R, t, _ = cv2.recoverPose(E, p1, p2, cameraMatrix=K, mask=mask.copy())
    return R, t.reshape(3)


# ----------------------------------------------------------------------------------------------
# demo
# ----------------------------------------------------------------------------------------------


def _demo(args: argparse.Namespace) -> int:
    import warnings

    import cv2
    import torch

    from bclfilter.api.core import BCLFilterWarning
    from bclfilter.geometry import rotation_error_deg, translation_error_deg

    if args.threads:
        torch.set_num_threads(args.threads)
    img1 = _read_image(ASSETS / "leuvenA.jpg")
    img2 = _read_image(ASSETS / "leuvenB.jpg")
    K = np.loadtxt(ASSETS / "K.txt").reshape(3, 3)
    kp1, kp2, idx, _scores = _feature_matches(img1, img2, args.features, args.matcher,
                                              args.n_features)
    p1, p2 = kp1[idx[:, 0]], kp2[idx[:, 1]]
    name = _FEATURE_NAMES[args.features]
    print(f"leuven pair (OpenCV sample data), {img1.shape[1]}x{img1.shape[0]} px; {name} "
          f"{len(kp1)} / {len(kp2)} keypoints, {len(idx)} {_MATCHER_NAMES[args.matcher]} "
          f"matches; threshold {args.threshold} px, {args.max_iters} robust iterations")

    filt, base = _make_filter(args)
    label = _label(base, None if args.refine == "none" else args.refine)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BCLFilterWarning)  # the banner said it loudly
        E_b, m_b, info = filt.find_essential(p1, p2, K, threshold=args.threshold,
                                             maxIters=args.max_iters, return_info=True)
    ms_b = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    E_c, m_c = cv2.findEssentialMat(p1, p2, K, cv2.USAC_MAGSAC, 0.999, args.threshold,
                                    args.max_iters)
    ms_c = (time.perf_counter() - t0) * 1e3
    E_c = None if E_c is None or E_c.shape[0] < 3 else E_c[:3]
    m_c = np.zeros((len(p1), 1), np.uint8) if m_c is None else m_c

    rows = []
    poses = {}
    for name, E, m, ms in ((label, E_b, m_b, ms_b), ("cv2 USAC_MAGSAC", E_c, m_c, ms_c)):
        sel = m.reshape(-1) > 0
        med = float(np.median(_sampson_px(E, p1, p2, K, K)[sel])) if E is not None and \
            sel.any() else float("nan")
        poses[name] = _pose(E, p1, p2, K, m)
        rows.append((name, int(sel.sum()), ms, med))
    a, b = m_b.reshape(-1) > 0, m_c.reshape(-1) > 0
    jacc = (a & b).sum() / max(1, (a | b).sum())
    (Rb, tb), (Rc, tc) = poses[label], poses["cv2 USAC_MAGSAC"]
    print()
    print("| method | inliers | ms | median Sampson error of inliers (px) |")
    print("|---|---|---|---|")
    for name, n_in, ms, med in rows:
        print(f"| {name} | {n_in} / {len(p1)} | {ms:.0f} | {med:.3f} |")
    print()
    if Rb is not None and Rc is not None:
        print(f"agreement: inlier sets overlap {jacc:.1%} (intersection / union); the two poses "
              f"differ by {float(rotation_error_deg(Rb, Rc)):.2f} deg in rotation and "
              f"{float(translation_error_deg(tb, tc)):.2f} deg in translation direction "
              f"(no ground truth exists for this pair)")
    else:
        print(f"agreement: inlier sets overlap {jacc:.1%}; one method found no pose")
    print(f"{label}: backend {info['backend']}, network kept {len(info['kept'])} points, "
          f"fallback: {info['fallback'] or 'none'}; timings (ms) "
          + ", ".join(f"{k} {v:.0f}" for k, v in info["timings"].items()))
    if args.out:
        from bclfilter.viz import draw_comparison

        try:
            draw_comparison(img1, img2, p1, p2, {label: m_b, "cv2 USAC_MAGSAC": m_c},
                            out=args.out, suptitle=f"leuven, {len(p1)} {name} matches, "
                                                   f"threshold {args.threshold} px")
        except ImportError as exc:  # matplotlib is the optional 'viz' extra
            print(f"picture: not written ({exc})")
            return 0
        print(f"picture: {args.out}")
    return 0


# ----------------------------------------------------------------------------------------------
# match
# ----------------------------------------------------------------------------------------------


def _load_K(path: str, name: str) -> np.ndarray:
    return _load_K_dist(path, name)[0]


def _load_K_dist(path: str, name: str):
    """A K file: 9 numbers (3x3, row-major), optionally followed by 4, 5, 8, 12 or 14 OpenCV
    distortion coefficients -> ``(K, dist or None)``."""
    try:
        vals = np.loadtxt(path, dtype=np.float64, ndmin=1).reshape(-1)
    except (OSError, ValueError) as exc:
        raise SystemExit(f"bclfilter: cannot read {name} from {path}: {exc}") from None
    if vals.size < 9 or vals.size - 9 not in (0, 4, 5, 8, 12, 14):
        raise SystemExit(f"bclfilter: {name} file {path} must hold a 3x3 matrix (9 numbers), "
                         f"optionally followed by 4, 5, 8, 12 or 14 distortion coefficients; "
                         f"got {vals.size} numbers")
    from bclfilter.api.checks import camera_matrix

    try:
        K = camera_matrix(name, vals[:9].reshape(3, 3))
    except ValueError as exc:
        raise SystemExit(f"bclfilter: {name} file {path}: {exc}") from None
    return K, (vals[9:] if vals.size > 9 else None)


def _distortion(args, d1_file, d2_file):
    """``(dist1, dist2)`` from --dist / --dist2 or the K files (flags win, and say so)."""
    d1 = np.asarray(args.dist, np.float64) if args.dist else d1_file
    d2 = np.asarray(args.dist2, np.float64) if args.dist2 else (
        d2_file if args.K2 else (d1 if args.dist else d1_file))
    for name, flag, from_file in (("--dist", args.dist, d1_file), ("--dist2", args.dist2,
                                                                    d2_file)):
        if flag and from_file is not None:
            _say(f"bclfilter: {name} given: the distortion in the K file is ignored")
    for name, d in (("--dist", d1), ("--dist2", d2)):
        if d is not None and d.size not in (4, 5, 8, 12, 14):
            raise SystemExit(f"bclfilter: {name} takes 4, 5, 8, 12 or 14 OpenCV distortion "
                             f"coefficients (k1 k2 p1 p2 [k3 ...]), got {d.size}")
    return d1, d2


def _intrinsics(args, img1, img2):
    from bclfilter.api.core import intrinsics_from_image_size

    if args.K2 and not args.K:
        raise SystemExit("bclfilter: --K2 needs --K (the first camera) too")
    if args.K:
        K1, args.dist_file1 = _load_K_dist(args.K, "--K")
        K2, args.dist_file2 = _load_K_dist(args.K2, "--K2") if args.K2 else (K1, None)
        return K1, K2, "file"
    if args.focal is not None:
        def k(img):
            h, w = img.shape[:2]
            cx, cy = args.pp if args.pp else ((w - 1) / 2, (h - 1) / 2)
            return np.array([[args.focal, 0, cx], [0, args.focal, cy], [0, 0, 1.0]])
        return k(img1), k(img2), "focal/pp flags"
    if args.pp:
        raise SystemExit("bclfilter: --pp needs --focal")
    K1 = intrinsics_from_image_size(img1.shape[1], img1.shape[0], args.fov)
    K2 = intrinsics_from_image_size(img2.shape[1], img2.shape[0], args.fov)
    _say("bclfilter: no --K / --focal given: APPROXIMATE intrinsics from the image size "
         f"(f = {K1[0, 0]:.0f} px); calibrate for accurate poses")
    return K1, K2, "image-size approximation"


def _npz_matches(path: str):
    try:
        data = np.load(path)
        keys = set(data.files)
    except Exception as exc:  # noqa: BLE001 - numpy raises many types for a bad file
        raise SystemExit(f"bclfilter: cannot read {path} as an npz file: "
                         f"{type(exc).__name__}: {exc}") from None
    if {"keypoints0", "keypoints1"} <= keys:  # LightGlue / SuperGlue / hloc names
        from bclfilter.api.inputs import split_matcher_output

        pred = {k: data[k] for k in keys}
        if not {"matches0", "matches"} & keys:
            raise SystemExit(f"bclfilter: {path} has LightGlue/hloc keypoints0/keypoints1 but "
                             f"neither 'matches0' (N0,) (-1 = unmatched) nor 'matches' (M, 2); "
                             f"it has {sorted(keys)}")
        try:
            kp1, kp2, idx, _ = split_matcher_output(pred)
        except TypeError as exc:
            raise SystemExit(f"bclfilter: {path}: {exc}") from None
        except ValueError as exc:
            raise SystemExit(f"bclfilter: {path}: {exc}") from None
        return (np.asarray(kp1, np.float64).reshape(-1, 2),
                np.asarray(kp2, np.float64).reshape(-1, 2), idx)
    for need in ("keypoints1", "keypoints2"):
        if need not in keys:
            raise SystemExit(f"bclfilter: {path} needs arrays 'keypoints1', 'keypoints2' and "
                             f"either 'matches' (M, 2) or 'descriptors1', 'descriptors2' (or "
                             f"LightGlue/hloc's 'keypoints0', 'keypoints1', 'matches0'); it "
                             f"has {sorted(keys)}")
    kp1 = np.asarray(data["keypoints1"], np.float64).reshape(-1, 2)
    kp2 = np.asarray(data["keypoints2"], np.float64).reshape(-1, 2)
    if "matches" in keys:
        m = np.asarray(data["matches"])
        if m.dtype.kind not in "iu":
            raise SystemExit(f"bclfilter: {path}: 'matches' must hold integer index pairs "
                             f"(M, 2), got dtype {m.dtype} (scores or coordinates by "
                             f"mistake? convert with .astype(int) if they are indices)")
        return kp1, kp2, m
    if {"descriptors1", "descriptors2"} <= keys:
        return _np_matches(kp1, kp2, data["descriptors1"], data["descriptors2"])
    raise SystemExit(f"bclfilter: {path} has keypoints but neither 'matches' nor "
                     f"'descriptors1'/'descriptors2'")


def _check_args(args: argparse.Namespace) -> None:
    """Every flag value in range and every output path writable, before any work."""
    from bclfilter.api import checks as _checks
    from bclfilter.devices import resolve_device

    def positive(flag, v, *, whole=False, top=math.inf):
        if v is None:
            return
        if not (math.isfinite(v) and 0 < v <= top) or (whole and v != int(v)):
            rng = f"in (0, {top:g}]" if math.isfinite(top) else "positive and finite"
            raise SystemExit(f"bclfilter: {flag} must be {rng}, got {v}")

    if getattr(args, "K2", None) and not args.K:
        raise SystemExit("bclfilter: --K2 needs --K (the first camera) too")
    if not getattr(args, "npz", None):
        _check_matching(args.features or "sift", args.matcher or "nn")
    if getattr(args, "pp", None) and getattr(args, "focal", None) is None and not args.K:
        raise SystemExit("bclfilter: --pp needs --focal")
    positive("--threshold", args.threshold)
    positive("--max-iters", args.max_iters, whole=True, top=_checks.MAX_ITERS)
    positive("--threads", args.threads, whole=True)
    positive("--n-features", args.n_features, whole=True)
    positive("--focal", getattr(args, "focal", None))
    fov = getattr(args, "fov", None)
    if fov is not None and not 0 < fov < 180:
        raise SystemExit(f"bclfilter: --fov must lie in (0, 180) degrees, got {fov}")
    pp = getattr(args, "pp", None)
    if pp is not None and not all(math.isfinite(v) for v in pp):
        raise SystemExit(f"bclfilter: --pp must be two finite numbers, got {pp}")
    try:
        resolve_device(args.device)
    except (ValueError, TypeError) as exc:
        raise SystemExit(f"bclfilter: --device: {exc}") from None
    for flag in ("json", "viz", "out"):
        target = getattr(args, flag, None)
        if not target:
            continue
        target = Path(target)
        if target.is_dir():
            raise SystemExit(f"bclfilter: --{flag} {target} is a directory; give a file name")
        parent = target.parent if str(target.parent) else Path(".")
        if not parent.is_dir():
            raise SystemExit(f"bclfilter: --{flag} {target}: directory {parent} does not exist")
        if not os.access(parent, os.W_OK):
            raise SystemExit(f"bclfilter: --{flag} {target}: directory {parent} is not "
                             f"writable")
    for flag in ("image1", "image2", "npz", "K", "K2", "weights"):
        src = getattr(args, flag, None)
        if src and not Path(src).is_file():
            what = "is a directory" if Path(src).is_dir() else (
                "is not a regular file" if Path(src).exists() else "does not exist")
            name = flag if flag.startswith("image") else f"--{flag}"
            raise SystemExit(f"bclfilter: {name} {src} {what}")


def _match(args: argparse.Namespace) -> int:
    import warnings

    import torch

    from bclfilter.api.core import BCLFilterWarning

    _check_args(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    img1, img2 = _read_image(args.image1), _read_image(args.image2)
    args.dist_file1 = args.dist_file2 = None
    K1, K2, source = _intrinsics(args, img1, img2)
    d1, d2 = _distortion(args, args.dist_file1, args.dist_file2)
    filt, base = _make_filter(args)  # a bad --weights file fails before the matching
    if args.npz:
        for flag in ("features", "matcher"):
            if getattr(args, flag) is not None:
                _say(f"bclfilter: --{flag} {getattr(args, flag)} is ignored: the keypoints and "
                     f"matches come from --npz {args.npz}")
        kp1, kp2, idx = _npz_matches(args.npz)
        features = f"npz:{args.npz}"
    else:
        args.features, args.matcher = args.features or "sift", args.matcher or "nn"
        # the scores (M,) are the matcher's confidence; nothing takes them yet
        kp1, kp2, idx, _scores = _feature_matches(img1, img2, args.features, args.matcher,
                                                  args.n_features)
        features = f"{args.features} ({args.n_features})" + (
            "" if args.matcher == "nn" else f" + {args.matcher}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BCLFilterWarning)
        kept, info = filt.filter_matches(kp1, kp2, idx, K1, K2, threshold=args.threshold,
                                         maxIters=args.max_iters, distCoeffs1=d1,
                                         distCoeffs2=d2, return_info=True)
    E = info["E"]
    R = t = None
    if E is not None and len(kept) >= 5:
        import cv2

        x1 = cv2.undistortPoints(kp1[kept[:, 0]].reshape(-1, 1, 2), K1, d1)
        x2 = cv2.undistortPoints(kp2[kept[:, 1]].reshape(-1, 1, 2), K2, d2)
        _, R, t, _ = cv2.recoverPose(E, x1, x2, cameraMatrix=np.eye(3))
    result = {
        "image1": str(args.image1), "image2": str(args.image2),
        "intrinsics": {"source": source, "K1": K1.tolist(), "K2": K2.tolist(),
                       "dist1": None if d1 is None else np.asarray(d1).tolist(),
                       "dist2": None if d2 is None else np.asarray(d2).tolist()},
        "features": features, "num_keypoints": [len(kp1), len(kp2)],
        "num_matches": int(len(idx)), "num_inliers": int(len(kept)),
        "threshold_px": args.threshold, "method": _label(base, args.refine),
        "backend": info["backend"], "fallback": info["fallback"], "weights": info["weights"],
        "E": None if E is None else np.asarray(E).tolist(),
        "R": None if R is None else R.tolist(),
        "t": None if t is None else t.reshape(3).tolist(),
        "timings_ms": info["timings"],
        "inlier_matches": np.asarray(kept).tolist(),
    }
    text = json.dumps(result, indent=1)
    if args.json:
        Path(args.json).write_text(text + "\n")
        _say(f"bclfilter: {len(kept)} / {len(idx)} matches kept; JSON written to {args.json}")
    else:
        print(text)
    if args.viz:
        from bclfilter.viz import draw_matches

        draw_matches(img1, img2, kp1[idx[:, 0]], kp2[idx[:, 1]], info["mask"],
                     title=result["method"], out=args.viz)
        _say(f"bclfilter: picture written to {args.viz}")
    return 0


# ----------------------------------------------------------------------------------------------
# bench (lazy)
# ----------------------------------------------------------------------------------------------


def _speed(argv: list[str]) -> int:
    """``bclfilter bench --speed ...``: the speed benchmark (``bclfilter.bench.speed``)."""
    from .bench import speed

    return int(speed.main(argv) or 0)


def _bench(argv: list[str]) -> int:
    if "--speed" in argv:
        return _speed([a for a in argv if a != "--speed"])
    import importlib

    try:
        bench = importlib.import_module(f"{__package__}.bench.runner")
    except ModuleNotFoundError as exc:
        if exc.name not in (f"{__package__}.bench", f"{__package__}.bench.runner"):
            raise
        _say("bclfilter bench: the benchmark package (bclfilter.bench) is not part of this "
             "install")
        return 2
    parser = argparse.ArgumentParser(prog="bclfilter bench",
                                     description=(bench.__doc__ or "").strip().split("\n")[0])
    bench.add_arguments(parser)
    return int(bench.run_from_args(parser.parse_args(argv)) or 0)


# ----------------------------------------------------------------------------------------------
# parser
# ----------------------------------------------------------------------------------------------


def _network_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--threshold", type=float, default=1.0, help="inlier threshold in pixels")
    p.add_argument("--refine", choices=_REFINE_CHOICES, default="poselib",
                   help="robust estimator after the network (default: poselib, the library's "
                        "default path; 'none': network only)")
    p.add_argument("--weights", help="BCLNet weights file or shipped name (v2; default: the "
                                     "shipped default / $BCLFILTER_WEIGHTS)")
    p.add_argument("--random-weights", action="store_true",
                   help="run the UNTRAINED network (seeded by --seed), clearly labelled")
    p.add_argument("--max-iters", type=int, default=10000,
                   help="robust-estimator iterations (OpenCV's default 1000 is too few for "
                        "nearest-neighbour SIFT matches with ~15%% inliers)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="torch device for the network")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: torch's own choice)")
    p.add_argument("--n-features", type=int, default=2000)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bclfilter", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:6]))
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="BCLNet vs USAC_MAGSAC on the bundled leuven pair")
    _network_flags(demo)
    demo.add_argument("--features", choices=tuple(_FEATURE_NAMES), default="sift",
                      help="keypoints (disk and aliked need the 'learned' extra)")
    demo.add_argument("--matcher", choices=tuple(_MATCHER_NAMES), default="nn",
                      help="nn (default, the paper's protocol), ratio (Lowe 0.8), mutual, or "
                           "lightglue (disk / aliked features)")
    demo.add_argument("--out", default="demo.png", help="picture to write ('' for none)")
    demo.set_defaults(func=_demo)

    match = sub.add_parser("match", help="filter the matches of two images")
    match.add_argument("image1")
    match.add_argument("image2")
    _network_flags(match)
    match.add_argument("--K", help="3x3 camera matrix (text) of image 1 (and 2)")
    match.add_argument("--K2", help="3x3 camera matrix (text) of image 2")
    match.add_argument("--focal", type=float, help="focal length in pixels (both images)")
    match.add_argument("--pp", type=float, nargs=2, metavar=("X", "Y"),
                       help="principal point (default: image centre)")
    match.add_argument("--fov", type=float, default=None,
                       help="field of view (deg) for the image-size approximation")
    match.add_argument("--dist", type=float, nargs="+", metavar="D",
                       help="OpenCV distortion coefficients k1 k2 p1 p2 [k3 ...] of image 1 "
                            "(and of image 2 without --K2); or append them to the --K file "
                            "after its 9 numbers")
    match.add_argument("--dist2", type=float, nargs="+", metavar="D",
                       help="distortion coefficients of image 2 (default: those of --K2's "
                            "file with --K2, else those of image 1)")
    match.add_argument("--features", choices=tuple(_FEATURE_NAMES), default=None,
                       help="detector when there is no --npz (default sift; disk and aliked "
                            "need the 'learned' extra: pip install \"bclfilter[learned]\")")
    match.add_argument("--matcher", choices=tuple(_MATCHER_NAMES), default=None,
                       help="when there is no --npz: nn (default, the paper's protocol), "
                            "ratio (Lowe 0.8), mutual, or lightglue (disk / aliked)")
    match.add_argument("--npz", help="npz with keypoints1, keypoints2 and matches or "
                                     "descriptors1/descriptors2, or LightGlue/hloc's "
                                     "keypoints0, keypoints1 and matches0 or matches "
                                     "(instead of --features)")
    match.add_argument("--json", help="write the JSON here instead of stdout")
    match.add_argument("--viz", help="write a picture of the kept matches (PNG)")
    match.set_defaults(func=_match)

    sub.add_parser("bench", add_help=False,
                   help="benchmark (bclfilter.bench.runner); 'bclfilter bench --help' for its "
                        "options")

    exp = sub.add_parser("export", help="write the network as ONNX or TorchScript "
                                        "(dynamic N and B; bclfilter.export)")
    exp.add_argument("--format", choices=("onnx", "torchscript"), required=True)
    exp.add_argument("--out", required=True, help="file to write")
    exp.add_argument("--precision", choices=("fp32", "fp16"), default="fp32")
    exp.add_argument("--weights", help="BCLNet weights file or shipped name (default: the "
                                       "shipped default / $BCLFILTER_WEIGHTS)")
    exp.add_argument("--opset", type=int, default=18, help="ONNX opset (>= 17)")
    exp.set_defaults(func=_export)
    parser.add_argument("--version", action="version",
                        version=f"bclfilter {_version()}")
    sub.add_parser("colmap", add_help=False, help="COLMAP verification / reconstruction "
                   "(bclfilter.colmap); 'bclfilter colmap --help'")
    return parser


def _user_error(exc: BaseException) -> int:
    """One line on stderr, exit status 2 (argparse's convention for usage errors)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if not text.startswith("bclfilter"):
        text = f"bclfilter: error: {text}"
    _say(text)
    return 2


def _version() -> str:
    from bclfilter import __version__

    return __version__


def _export(args: argparse.Namespace) -> int:
    from bclfilter.export import export_model
    from bclfilter.weights import WeightsError, load_model

    try:
        model = load_model(args.weights) if args.weights else load_model()
    except WeightsError as exc:
        raise SystemExit(f"bclfilter export: {exc}") from None
    t0 = time.perf_counter()
    out = export_model(args.out, format=args.format, model=model, precision=args.precision,
                       opset=args.opset)
    _say(f"bclfilter export: {args.format} ({args.precision}) written to {out} in "
         f"{time.perf_counter() - t0:.0f} s; inputs x (B, N, 4), outputs kept (B, N2), "
         f"weights (B, N2) (N2 = config.kept_sizes(N)[1]); open it with "
         f"bclfilter.export.load_exported({str(out)!r})")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "bench":
            return _bench(argv[1:])
        if argv and argv[0] == "colmap":  # SfM (bclfilter.colmap, needs the colmap extra)
            from bclfilter.colmap.cli import main as colmap_main
            return colmap_main(argv[1:])
        args = build_parser().parse_args(argv)
        if args.func is _demo:
            _check_args(args)
        return args.func(args)
    except SystemExit as exc:
        if isinstance(exc.code, str) and not os.environ.get("BCLFILTER_DEBUG"):
            return _user_error(exc.code)
        raise
    except (ValueError, TypeError, OSError, ImportError) as exc:  # bad input, a missing extra
        if os.environ.get("BCLFILTER_DEBUG"):
            raise
        return _user_error(exc)


if __name__ == "__main__":
    sys.exit(main())
