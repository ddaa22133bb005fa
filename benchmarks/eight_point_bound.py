"""Is the network's eight-point head the limit of "network only" on the Strecha scenes?

The v2 network-only targets (Strecha gaps 2-4: plain NN >= 63.3 mAP5, ratio 0.8 >= 80) are
judged on the E of the network's last step: the weighted eight-point on the N/4 points the
second pruning module keeps (``model.bclnet.eight_point_and_verify``, conditioned as the
weights' config says). This script feeds the same eight-point other weights on the same
matches (``strecha_estimation.make_pairs``: SIFT 2000, 1024 px, plain NN or ratio 0.8) and
scores each E like the evaluation does (``recover_pose``, max(rotation, translation) error):

* ``ideal, all N``: weight 1 where the ground-truth Sampson error is below tau px, else 0;
* ``ideal, kept N/4``: the same, only on the points the network keeps (``kept[1]``);
* ``network``: the network's own weights on its kept points, scored as the evaluation's
  network-only row (``strecha_estimation.run_method("network")``, the paper's protocol:
  ``evaluation.network_only_pose``).

If the ideal rows reach the targets, the head is not the limit and the weights are.
``--keep-ratios`` adds the network with another pruning ratio at inference (the trained one is
``config.ratio`` = 0.5: each module keeps half), scored the same way: does keeping more
points help?

    OMP_NUM_THREADS=1 python benchmarks/eight_point_bound.py --weights v2
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))   # its sibling script

TAUS = (0.5, 1.0, 2.0)


def pose_error(E: np.ndarray, h1: np.ndarray, h2: np.ndarray, mask: np.ndarray, R_gt, t_gt
               ) -> float:
    """max(rotation, translation) error in degrees of the pose in E (cheirality on ``mask``)."""
    from bclfilter.geometry import pose_error_deg, recover_pose

    R, t, _, _ = recover_pose(E, h1[mask], h2[mask])
    return float(max(pose_error_deg(R, t, R_gt, t_gt)))


def keep_ratio_models(model, ratios) -> dict[float, object]:
    """The same weights at other pruning ratios (``BCLNetConfig.ratio``), eval mode."""
    import dataclasses

    out = {}
    for r in ratios:
        m = type(model)(dataclasses.replace(model.config, ratio=r))
        m.load_state_dict(model.state_dict())
        out[r] = m.eval()
    return out


def pair_errors(model, p, others: dict | None = None) -> dict[str, float]:
    """Every row's error (degrees) on one pair ``p`` of ``strecha_estimation.make_pairs``."""
    import strecha_estimation as se

    from bclfilter.geometry import (
        essential_from_pose,
        pose_error_deg,
        sampson_distance,
        weighted_eight_point,
    )

    x1, x2, _ = se.pts(p)
    K1, K2 = p["K1"], p["K2"]
    h1, h2 = se._normalize(x1, K1), se._normalize(x2, K2)
    focal = np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])
    x = torch.tensor(np.c_[h1, h2], dtype=torch.float32)[None]          # (1, N, 4)
    t_gt = p["t"] / np.linalg.norm(p["t"])
    E_gt = essential_from_pose(torch.tensor(p["R"])[None], torch.tensor(t_gt)[None])
    err_px = np.sqrt(sampson_distance(x.double(), E_gt)[0].numpy()) * focal
    with torch.no_grad():
        out = model(x)
    kept = out.kept[1][0].numpy()
    conditioned = model.config.eight_point == "conditioned"
    rows = {}
    for tau in TAUS:
        for where, idx in (("all N", np.arange(len(h1))), ("kept N/4", kept)):
            m = err_px[idx] < tau
            if m.sum() < 8:
                rows[f"ideal (< {tau:g} px), {where}"] = 180.0
                continue
            w = torch.tensor(m, dtype=torch.float64)[None]
            E = weighted_eight_point(x[:, idx].double(), w, conditioned=conditioned)[0].numpy()
            rows[f"ideal (< {tau:g} px), {where}"] = pose_error(E, h1[idx], h2[idx], m,
                                                                p["R"], t_gt)
    # scored exactly as the evaluation's network-only row
    R, t = se.run_method("network", p)
    rows["network (its weights, kept N/4)"] = 180.0 if R is None else float(
        max(pose_error_deg(R, t, p["R"], p["t"])))
    for r, m in (others or {}).items():
        R, t = se._network_only(x1, x2, K1, K2, model=m)
        rows[f"network, keep ratio {r:g}"] = 180.0 if R is None else float(
            max(pose_error_deg(R, t, p["R"], p["t"])))
    rows["_inliers_1px"] = float((err_px < 1.0).sum())
    rows["_kept_inliers_1px"] = float((err_px[kept] < 1.0).sum())
    return rows


def table(per_pair: list[dict[str, float]], title: str) -> str:
    keys = [k for k in per_pair[0] if not k.startswith("_")]
    lines = [f"{title}: {len(per_pair)} pairs; median matches under 1 px: all N "
             f"{np.median([r['_inliers_1px'] for r in per_pair]):.0f}, kept N/4 "
             f"{np.median([r['_kept_inliers_1px'] for r in per_pair]):.0f}", "",
             "| eight-point weights | mAP5 | median error (deg) |", "|---|---|---|"]
    for k in keys:
        e = np.array([r[k] for r in per_pair])
        lines.append(f"| {k} | {100 * np.mean(e < 5):.1f} | {np.median(e):.2f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    import strecha_estimation as se

    from bclfilter.weights import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default="v2", help="shipped name or file")
    ap.add_argument("--gaps", default="2,3,4")
    ap.add_argument("--match", default="nn,ratio")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--keep-ratios", default="", help="e.g. 0.5,0.6,0.7,0.8")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    os.environ["BCLFILTER_WEIGHTS"] = args.weights      # the network row's pipeline too
    model = load_model(args.weights, precision="fp32")
    gaps = tuple(int(g) for g in args.gaps.split(","))
    others = keep_ratio_models(model, [float(r) for r in args.keep_ratios.split(",") if r])
    for match in args.match.split(","):
        per_pair = [pair_errors(model, p, others) for p in se.make_pairs(gaps, match)]
        print(table(per_pair, f"Strecha gaps {args.gaps}, {match}, weights {args.weights}"))
        print()


if __name__ == "__main__":
    main()
