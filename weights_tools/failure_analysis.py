"""Why BCLNet's network-only estimate fails on real photos: a reproducible failure analysis.

    python -m weights_tools.failure_analysis                       # shipped mini set, all parts
    python -m weights_tools.failure_analysis --images DIR --parts ranges,heads
    python -m weights_tools.failure_analysis --json out.json

Measures, for the given weights (default: the shipped ones, ``load_model()``), on real scenes
(``images:`` suite; default the shipped Strecha mini set, VALIDATION ONLY), on rendered pairs
(``rendered-v1``) and on the synthetic generator:

``ranges``   coordinate ranges of the normalized input (what the network sees) per source,
             next to the training generator's (FOV 40-100 deg).
``heads``    per source: what carries the weighted eight-point (effective number of points,
             points holding 90 % of the weight, weight mass on true inliers, inlier share of the
             N/4 survivors vs of the input), E_hat's pose error, how close it is to the prior
             ``R = I, t = (0, 0, 1)``, and the same weights fed to other eight-points:
             float64, Hartley-normalized (isotropic, weighted centroid / scale), and with
             the essential projection (singular values (1, 1, 0)); plus oracles (the
             survivors that are true inliers, ``ys < 1e-4`` and strict ``ys < 1e-6``,
             uniform weights, Hartley-normalized) and an IRLS variant (3 re-solves with the
             weights times the network's own score ``1e-4 / (1e-4 + r)``).
``conditioning``  singular values of the weighted design matrix, raw vs Hartley-normalized.
``n_ratio``  ratio-tested real matches sub-sampled to N = 300 / 500 / 800, and the synthetic
             generator at inlier ratios 30 / 60 / 90 %.
``fov``      synthetic FOV sweep (``SyntheticConfig(fov_deg_range=...)``).

The model is not changed: every variant recomputes E from the weights the network produced.
Inlier labels everywhere: the protocol's ``ys < 1e-4`` (squared symmetric epipolar distance,
normalized). Pose error = max(rotation error, translation-direction error), network-only
protocol (``cv2.recoverPose`` on the 10 % smallest residuals under the estimate).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
import torch

from bclfilter.bench.evaluation import network_only_pose
from bclfilter.geometry import pose_error_deg
from bclfilter.weights import load_model

INLIER = 1e-4
#: a strict label: symmetric epipolar distance 1e-3 (normalized), 0.6 px at f = 575 px
STRICT = 1e-6
PARTS = ("ranges", "heads", "conditioning", "n_ratio", "fov")


# ----------------------------------------------------------------------------- eight-points


def _design(x: np.ndarray) -> np.ndarray:
    """``(N, 9)`` rows of the official formulation (see bclfilter.geometry)."""
    x1, y1, x2, y2 = x.T
    return np.stack([x2 * x1, x2 * y1, x2, y2 * x1, y2 * y1, y2, x1, y1, np.ones_like(x1)], 1)


def _eight_point(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    # float64 re-implementation of the model's weighted eight-point (eigh of X^T W X); written
    # by hand because the point is to vary its numerics, not to call a library solver.
    X = _design(x)
    M = X.T @ (w[:, None] * X)
    _, vecs = np.linalg.eigh(M)
    E = vecs[:, 0].reshape(3, 3)
    return E / np.linalg.norm(E)


def _hartley(p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(3, 3)`` similarity moving the weighted centroid to 0, mean distance to sqrt(2)."""
    c = (w[:, None] * p).sum(0) / w.sum()
    d = (w * np.linalg.norm(p - c, axis=1)).sum() / w.sum()
    s = math.sqrt(2.0) / max(d, 1e-12)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def _eight_point_hartley(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    T1, T2 = _hartley(x[:, :2], w), _hartley(x[:, 2:], w)
    h1 = np.c_[x[:, :2], np.ones(len(x))] @ T1.T
    h2 = np.c_[x[:, 2:], np.ones(len(x))] @ T2.T
    En = _eight_point(np.c_[h1[:, :2], h2[:, :2]], w)
    E = T2.T @ En @ T1
    return E / np.linalg.norm(E)


def _eight_point_irls(x: np.ndarray, w: np.ndarray, iters: int = 3) -> np.ndarray:
    """Hartley eight-point, then ``iters`` re-solves with ``w * th / (th + r)``: the network's
    own inlier score under the current estimate (``th`` = 1e-4) as an IRLS reweighting."""
    E = _eight_point_hartley(x, w)
    for _ in range(iters):
        r = _residuals(x, E)
        E = _eight_point_hartley(x, w * INLIER / (INLIER + r))
    return E


def _essential_projection(E: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(E)
    E = U @ np.diag([1.0, 1.0, 0.0]) @ Vt
    return E / np.linalg.norm(E)


def _residuals(x: np.ndarray, E: np.ndarray) -> np.ndarray:
    x1 = np.c_[x[:, :2], np.ones(len(x))]
    x2 = np.c_[x[:, 2:], np.ones(len(x))]
    Ex1, Etx2 = x1 @ E.T, x2 @ E
    num = np.sum(x2 * Ex1, 1) ** 2
    return num * (1 / (Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + 1e-15)
                  + 1 / (Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2 + 1e-15))


def _pose_of(E: np.ndarray, x: np.ndarray) -> tuple:
    return network_only_pose(E, x, _residuals(x, E))


def _rot_angle(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


# ----------------------------------------------------------------------------- sources


def _real_pairs(spec: str, ratio: float | None, gaps: str):
    from bclfilter.bench.suites import load_suite

    s = load_suite(f"images:{spec}", gaps=gaps, ratio=ratio)
    return [(p.xs.astype(np.float64), p.ys, p.R, p.t) for p in s], s


def _rendered_pairs(count: int):
    from bclfilter.bench.suites import load_suite

    s = load_suite("rendered-v1", limit=count)
    return [(p.xs.astype(np.float64), p.ys, p.R, p.t) for p in s]


def _synthetic_pairs(seed: int, count: int, **cfg):
    from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs

    ps = generate_pairs(seed, count, SyntheticConfig.from_dict(cfg))
    return [(p.xs.astype(np.float64), p.ys, p.R, p.t) for p in ps]


# ----------------------------------------------------------------------------- per pair


def analyse_pair(model, x, ys, R_gt, t_gt) -> dict:
    """Everything the tables need for one pair (N, 4) normalized."""
    with torch.inference_mode():
        out = model(torch.as_tensor(x, dtype=torch.float32)[None])
    gt = ys < INLIER
    kept = out.kept[1][0].numpy()
    w = out.eight_point_weights[0].double().numpy()
    xk = x[kept]
    gk = gt[kept]
    ws = np.sort(w)[::-1] / w.sum()
    rec = {
        "n": len(x), "inlier_ratio": float(gt.mean()), "survivor_inlier_ratio": float(gk.mean()),
        "n_eff": float(1.0 / np.sum((w / w.sum()) ** 2)),
        "n90": int(np.searchsorted(np.cumsum(ws), 0.9) + 1),
        "mass_on_inliers": float(w[gk].sum() / w.sum()),
        "mass_on_strict": float(w[ys[kept] < STRICT].sum() / w.sum()),
        "top20_inliers": float(gk[np.argsort(-w)[:20]].mean()),
        "gt_rot_deg": _rot_angle(R_gt), "gt_abs_tz": float(abs(t_gt[2]) / np.linalg.norm(t_gt)),
    }
    variants = {
        "model": out.E_hat[0].double().numpy(),
        "float64": _eight_point(xk, w),
        "hartley": _eight_point_hartley(xk, w),
    }
    variants["hartley+proj"] = _essential_projection(variants["hartley"])
    variants["hartley+irls"] = _eight_point_irls(xk, w)
    if gk.sum() >= 8:
        variants["oracle"] = _eight_point_hartley(xk[gk], np.ones(int(gk.sum())))
    strict = ys[kept] < STRICT
    if strict.sum() >= 8:
        variants["oracle_strict"] = _eight_point_hartley(xk[strict], np.ones(int(strict.sum())))
    for name, E in variants.items():
        R, t = _pose_of(E, x)
        eR, et = pose_error_deg(R, t, R_gt, t_gt)
        rec[f"err_{name}"] = float(max(eR, et)) if np.isfinite(max(eR, et)) else 180.0
        if name == "model":
            rec["err_R_model"], rec["err_t_model"] = float(eR), float(et)
            rec["est_rot_deg"] = _rot_angle(R) if R is not None else float("nan")
            rec["est_abs_tz"] = float(abs(t.reshape(3)[2])) if t is not None else float("nan")
    # conditioning of the weighted design matrix (raw vs Hartley), singular values
    sw = np.sqrt(w / w.sum())[:, None]
    s_raw = np.linalg.svd(sw * _design(xk), compute_uv=False)
    T1, T2 = _hartley(xk[:, :2], w), _hartley(xk[:, 2:], w)
    h1 = np.c_[xk[:, :2], np.ones(len(xk))] @ T1.T
    h2 = np.c_[xk[:, 2:], np.ones(len(xk))] @ T2.T
    s_h = np.linalg.svd(sw * _design(np.c_[h1[:, :2], h2[:, :2]]), compute_uv=False)
    rec["sv_raw"] = s_raw.tolist()
    rec["sv_hartley"] = s_h.tolist()
    return rec


def _acc(errs, th=5.0) -> float:
    return float(np.mean(np.asarray(errs) < th))


def _row(label: str, recs: list[dict]) -> str:
    e = {k: [r[f"err_{k}"] for r in recs if f"err_{k}" in r]
         for k in VARIANTS}
    cells = [label, f"{len(recs)}", f"{np.mean([r['n'] for r in recs]):.0f}",
             f"{100 * np.mean([r['inlier_ratio'] for r in recs]):.1f}",
             f"{100 * np.mean([r['survivor_inlier_ratio'] for r in recs]):.1f}",
             f"{np.median([r['n_eff'] for r in recs]):.1f}",
             f"{np.median([r['n90'] for r in recs]):.0f}",
             f"{100 * np.mean([r['mass_on_inliers'] for r in recs]):.1f}",
             f"{100 * np.mean([r['mass_on_strict'] for r in recs]):.1f}",
             f"{100 * np.mean([r['top20_inliers'] for r in recs]):.0f}"]
    for k in VARIANTS:
        cells.append(f"{_acc(e[k]):.2f} / {np.median(e[k]):.1f}" if e[k] else "-")
    cells += [f"{np.nanmean([r['est_abs_tz'] for r in recs]):.2f}",
              f"{np.mean([r['gt_abs_tz'] for r in recs]):.2f}",
              f"{np.nanmedian([r['est_rot_deg'] for r in recs]):.1f}",
              f"{np.median([r['gt_rot_deg'] for r in recs]):.1f}"]
    return "| " + " | ".join(cells) + " |"


VARIANTS = ("model", "float64", "hartley", "hartley+proj", "hartley+irls", "oracle",
            "oracle_strict")
HEAD_HEADER = (
    "| source | pairs | N | inl % | inl % of N/4 survivors | n_eff (med) | n90 (med) | "
    "weight on inliers % | weight on ys<1e-6 % | top-20 inliers % | acc@5 / med err: model E "
    "| float64 | Hartley | Hartley+proj | Hartley+IRLS | oracle | oracle ys<1e-6 | "
    "mean abs(t_z) est | gt | med rot est (deg) | gt |\n"
    "|" + "---|" * 22)


def _analyse(model, pairs) -> list[dict]:
    return [analyse_pair(model, *p) for p in pairs]


# ----------------------------------------------------------------------------- parts


def part_ranges(real, rendered, args) -> dict:
    print("\n## Coordinate ranges of the normalized input (x = K^-1 [u v 1])\n")
    print("| source | pairs | hor. FOV (deg) | 95th pct abs(x) | max abs(x) | 95th pct abs(y) |"
          " max abs(y) |")
    print("|" + "---|" * 7)
    out = {}
    srcs = {f"real ({args.images})": real,
            "rendered-v1": rendered,
            "synthetic training default (FOV 40-100)": _synthetic_pairs(7, 40, n_points=500)}
    for fov in ((15, 25), (40, 60), (70, 100)):
        srcs[f"synthetic FOV {fov[0]}-{fov[1]}"] = _synthetic_pairs(7, 20, n_points=500,
                                                                   fov_deg_range=fov)
    for name, pairs in srcs.items():
        xs = np.concatenate([np.r_[p[0][:, 0], p[0][:, 2]] for p in pairs])
        ys = np.concatenate([np.r_[p[0][:, 1], p[0][:, 3]] for p in pairs])
        fov = 2 * np.degrees(np.arctan(np.max(np.abs(xs))))
        row = [np.percentile(np.abs(xs), 95), np.abs(xs).max(), np.percentile(np.abs(ys), 95),
               np.abs(ys).max()]
        out[name] = {"fov_from_max_x": fov, "p95_x": row[0], "max_x": row[1], "p95_y": row[2],
                     "max_y": row[3]}
        print(f"| {name} | {len(pairs)} | ~{fov:.0f} | " + " | ".join(f"{v:.3f}" for v in row)
              + " |")
    return out


def part_heads(model, sources: dict) -> dict:
    print("\n## What feeds the eight-point, and the same weights in other eight-points\n")
    print("acc@5 = share of pairs with pose error < 5 deg; med err in degrees.")
    print(HEAD_HEADER)
    out = {}
    for name, pairs in sources.items():
        recs = _analyse(model, pairs)
        out[name] = recs
        print(_row(name, recs))
    return out


def part_conditioning(head_recs: dict) -> dict:
    print("\n## Singular values of the weighted design matrix sqrt(w) X (9 columns), medians\n")
    print("| source | raw s1 | raw s8 | raw s9 | raw s1/s8 | Hartley s1 | Hartley s8 | "
          "Hartley s9 | Hartley s1/s8 |")
    print("|" + "---|" * 9)
    out = {}
    for name, recs in head_recs.items():
        r = np.array([x["sv_raw"] for x in recs])
        h = np.array([x["sv_hartley"] for x in recs])
        vals = [np.median(r[:, 0]), np.median(r[:, 7]), np.median(r[:, 8]),
                np.median(r[:, 0] / r[:, 7]), np.median(h[:, 0]), np.median(h[:, 7]),
                np.median(h[:, 8]), np.median(h[:, 0] / h[:, 7])]
        out[name] = vals
        print(f"| {name} | " + " | ".join(f"{v:.3g}" for v in vals) + " |")
    return out


def part_n_ratio(model, args) -> dict:
    print("\n## N and inlier-ratio dependence\n")
    print(HEAD_HEADER)
    out = {}
    real, _ = _real_pairs(args.images, 0.8, args.gaps)
    rng = np.random.default_rng(0)
    for n in (300, 500, 800):
        pairs = []
        for x, ys, R, t in real:
            if len(x) > n:
                idx = np.sort(rng.choice(len(x), n, replace=False))
                x, ys = x[idx], ys[idx]
            if len(x) >= 64:
                pairs.append((x, ys, R, t))
        name = f"real ratio 0.8, N <= {n}"
        out[name] = _analyse(model, pairs)
        print(_row(name, out[name]))
    for r in (0.3, 0.6, 0.9):
        for n in (300, 800):
            name = f"synthetic default, N {n}, {int(100 * r)} % inliers"
            out[name] = _analyse(model, _synthetic_pairs(123, args.synthetic_pairs, n_points=n,
                                                         inlier_ratio=r))
            print(_row(name, out[name]))
    return out


def part_fov(model, args) -> dict:
    print("\n## FOV sweep, synthetic generator (N 1000)\n")
    print(HEAD_HEADER)
    out = {}
    for fov in ((15, 25), (25, 40), (40, 60), (70, 100)):
        for r in (0.3, 0.6):
            name = f"FOV {fov[0]}-{fov[1]}, {int(100 * r)} % inliers"
            out[name] = _analyse(model, _synthetic_pairs(123, args.synthetic_pairs,
                                                         n_points=1000, inlier_ratio=r,
                                                         fov_deg_range=fov))
            print(_row(name, out[name]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m weights_tools.failure_analysis",
                                 description=__doc__.strip().splitlines()[0])
    ap.add_argument("--weights", default=None, help="weights file (default: the shipped one)")
    ap.add_argument("--images", default="strecha-mini",
                    help="images: suite spec (default strecha-mini, the shipped set)")
    ap.add_argument("--gaps", default="2,3,4")
    ap.add_argument("--rendered", type=int, default=40, help="rendered-v1 pairs (default 40)")
    ap.add_argument("--synthetic-pairs", type=int, default=12,
                    help="synthetic pairs per row (default 12)")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {PARTS}")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None, help="write all per-pair records here")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        ap.error(f"unknown part(s) {bad}; choose from {PARTS}")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    model = load_model(args.weights)
    print(f"# failure analysis: weights {args.weights or 'shipped (load_model())'}, images:"
          f"{args.images} gaps {args.gaps}, rendered-v1 first {args.rendered}, "
          f"{args.synthetic_pairs} synthetic pairs per row (seed 123)")
    real_nn, _ = _real_pairs(args.images, None, args.gaps)
    real_r8, _ = _real_pairs(args.images, 0.8, args.gaps)
    rendered = _rendered_pairs(args.rendered)
    result: dict = {"args": vars(args)}
    if "ranges" in parts:
        result["ranges"] = part_ranges(real_nn, rendered, args)
    if "heads" in parts or "conditioning" in parts:
        sources = {"real, plain NN": real_nn, "real, ratio 0.8": real_r8,
                   "rendered-v1": rendered,
                   "synthetic default (training)": _synthetic_pairs(
                       123, 3 * args.synthetic_pairs, n_points=2000)}
        heads = part_heads(model, sources)
        result["heads"] = heads
        if "conditioning" in parts:
            result["conditioning"] = part_conditioning(heads)
    if "n_ratio" in parts:
        result["n_ratio"] = part_n_ratio(model, args)
    if "fov" in parts:
        result["fov"] = part_fov(model, args)
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
