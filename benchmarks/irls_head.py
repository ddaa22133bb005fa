"""Network only with re-solves of the eight-point: what IRLS on the network's own weights buys.

The v2 network-only target on Strecha (plain NN >= 63.3 mAP5) is judged on the E of the
network's last step. ``benchmarks/eight_point_bound.py`` showed that ideal weights on the
network's kept N/4 solve every pair, so the weights, not the head, are the limit. This script
keeps the network's weights and re-solves its eight-point (``BCLNetConfig.irls_steps``,
``geometry.reweighted_eight_point``): each re-solve multiplies them by the verification score
``th / (th + d)`` under the previous E. Variants (``--variants``, comma-separated):

* ``none``: the paper's single solve (the network as trained);
* ``const:TH:K``: K re-solves at threshold TH;
* ``anneal:TH0:TH1:K``: K re-solves, thresholds geometric from TH0 to TH1 (what
  ``BCLNetConfig(irls_steps=K, irls_final_threshold=TH1)`` does with ``inlier_threshold`` TH0).

Suites (``--suites``): ``strecha-nn``, ``strecha-ratio``, a bench suite name, or a bench suite
with stored Lowe ratios plus ``-ratio`` (``rendered-v1-ratio``: its pairs with the ratio test
at 0.8, generated data standing in for ratio-tested photos).

``--keep-ratios`` repeats every table with the same weights at other pruning ratios
(``BCLNetConfig.ratio``, both modules; trained at 0.5): with ratio-tested matches the kept N/4
(about 90 points) is what limits the eight-point (docs/failure_analysis.md).

Every row is scored with the paper's network-only pose (``evaluation.network_only_pose``:
cheirality on the 10 % of matches with the smallest residual under the final E), on Strecha
gaps 2-4 (SIFT 2000, 1024 px, plain NN and ratio 0.8; ``strecha_estimation.make_pairs``) and
the first ``--limit`` pairs of the generated bench suites. Printed: mAP5 / mAP10 / mAP20 in %
and the median max(rotation, translation) error in degrees. The weights' own config is
ignored here (each variant sets the re-solves itself).

    OMP_NUM_THREADS=1 python benchmarks/irls_head.py --weights v2 --limit 100
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))   # its sibling script

DEFAULT_VARIANTS = ("none,const:1e-6:5,const:1e-6:10,anneal:1e-4:1e-6:5,anneal:1e-4:1e-6:10,"
                    "anneal:1e-4:1e-7:10,anneal:1e-5:1e-7:10")


def thresholds(variant: str) -> list[float]:
    """The re-solves' thresholds of a variant name (see the module docstring)."""
    parts = variant.split(":")
    if parts == ["none"]:
        return []
    if parts[0] == "const" and len(parts) == 3:
        return [float(parts[1])] * int(parts[2])
    if parts[0] == "anneal" and len(parts) == 4:
        return [float(v) for v in np.geomspace(float(parts[1]), float(parts[2]), int(parts[3]))]
    raise ValueError(f"variant must be none, const:TH:K or anneal:TH0:TH1:K, got {variant!r}")


def pair_errors(model, x: np.ndarray, R_gt, t_gt, variants) -> dict[str, float]:
    """max(rotation, translation) error (degrees; 180 where no pose) of each variant on one
    pair ``x (N, 4)`` of normalized matches."""
    from bclfilter.bench.evaluation import network_only_pose
    from bclfilter.geometry import (
        pose_error_deg,
        reweighted_eight_point,
        symmetric_epipolar_distance,
    )

    xt = torch.tensor(x, dtype=torch.float64)[None]
    with torch.no_grad():
        out = model(xt.float())
    xk = xt[0, out.kept[1][0]][None]
    w = out.eight_point_weights.double()
    conditioned = model.config.eight_point == "conditioned"
    errs = {}
    for v in variants:
        E = reweighted_eight_point(xk, w, thresholds(v), conditioned=conditioned)
        res = symmetric_epipolar_distance(xt, E)[0].numpy()
        R, t = network_only_pose(E[0].numpy(), x, res)
        errs[v] = 180.0 if R is None else float(max(pose_error_deg(R, t, R_gt, t_gt)))
    return errs


def table(per_pair: list[dict[str, float]], title: str) -> str:
    lines = [f"{title}: {len(per_pair)} pairs", "",
             "| eight-point re-solves | mAP5 | mAP10 | mAP20 | median error (deg) |",
             "|---|---|---|---|---|"]
    for v in per_pair[0]:
        e = np.array([r[v] for r in per_pair])
        lines.append(f"| {v} | {100 * np.mean(e < 5):.1f} | {100 * np.mean(e < 10):.1f} | "
                     f"{100 * np.mean(e < 20):.1f} | {np.median(e):.2f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    from bclfilter.weights import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default="v2", help="shipped name or file")
    ap.add_argument("--variants", default=DEFAULT_VARIANTS)
    ap.add_argument("--limit", type=int, default=100, help="pairs of each generated suite")
    ap.add_argument("--suites", default="strecha-nn,strecha-ratio,rendered-v1,synthetic-v1")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--keep-ratios", default="", help="e.g. 0.5,0.6,0.7,0.8 (default: the "
                    "weights' own)")
    ap.add_argument("--min-kept", default="", help="e.g. 0,128,256: BCLNetConfig.min_kept "
                    "floors to try at every keep ratio (default: the weights' own)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    variants = args.variants.split(",")
    for v in variants:
        thresholds(v)                                   # a bad name fails before any work
    model = load_model(args.weights, precision="fp32")
    os.environ["BCLFILTER_WEIGHTS"] = args.weights
    ratios = [float(r) for r in args.keep_ratios.split(",") if r] or [model.config.ratio]
    floors = [int(m) for m in args.min_kept.split(",") if m] or [model.config.min_kept]
    for suite, ratio, floor in [(s, r, m) for s in args.suites.split(",") for r in ratios
                                for m in floors]:
        run_suite(model_at_ratio(model, ratio, floor), suite, variants, args.limit,
                  f"weights {args.weights}, keep ratio {ratio:g}, min_kept {floor}")


def model_at_ratio(model, ratio: float, min_kept: int | None = None):
    """The same weights at pruning ratio ``ratio`` (and floor ``min_kept``; default the
    config's), eval mode, without the config's own re-solves (each variant sets its own, so
    the forward need not run them)."""
    import dataclasses

    floor = model.config.min_kept if min_kept is None else min_kept
    m = type(model)(dataclasses.replace(model.config, ratio=ratio, min_kept=floor,
                                        irls_steps=0))
    m.load_state_dict(model.state_dict())
    return m.eval()


def run_suite(model, suite: str, variants, limit: int, label: str) -> None:
    """Print the table of one suite (``strecha-nn``, ``strecha-ratio`` or a bench suite)."""
    import strecha_estimation as se

    from bclfilter.bench.suites import load_suite

    t0 = time.time()
    if suite.startswith("strecha-"):
        match = suite.split("-", 1)[1]
        rows = []
        for p in se.make_pairs((2, 3, 4), match):
            x1, x2, _ = se.pts(p)
            x = np.c_[se._normalize(x1, p["K1"]), se._normalize(x2, p["K2"])]
            rows.append(pair_errors(model, x, p["R"], p["t"], variants))
        title = f"Strecha 1024 px gaps 2-4, {match}"
    elif suite.endswith("-ratio"):
        # a generated suite's pairs with Lowe's ratio test (0.8) on their stored ratios: the
        # small-N, high-inlier matches of ratio-tested photos, without using Strecha
        rows = []
        for p in load_suite(suite[:-len("-ratio")], limit=limit):
            keep = np.asarray(p.ratios) < 0.8
            if keep.sum() >= model.config.min_correspondences:
                rows.append(pair_errors(model, p.xs[keep].astype(np.float64), p.R, p.t,
                                        variants))
        title = f"{suite} (first {limit}, those with >= {model.config.min_correspondences} " \
                f"matches left)"
    else:
        rows = [pair_errors(model, p.xs.astype(np.float64), p.R, p.t, variants)
                for p in load_suite(suite, limit=limit)]
        title = f"{suite} (first {limit})"
    print(table(rows, f"{title}, {label} ({time.time() - t0:.0f} s)"))
    print(flush=True)


if __name__ == "__main__":
    main()
