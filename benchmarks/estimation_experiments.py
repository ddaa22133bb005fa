"""Variants of the network-guided estimation on Strecha, the network run once per pair.

    OMP_NUM_THREADS=1 python benchmarks/estimation_experiments.py --gaps 2,3,4 --match nn \\
        --variants prosac:1000,prosac:5000,top4:1000

A variant is ``KIND:MAX_ITERS`` with KIND ``prosac`` (PoseLib's progressive sampling on all
points in BCLNet's order, the default path), ``top2`` / ``top4`` (plain PoseLib on the
best-ranked N/2 or N/4), ``plain`` (PoseLib alone, no network), ``kp-prefilter``,
``kp-order``, ``kp-second`` (with AdaLAM on the keypoint frames: see ``adalam_variants``).
Every variant ends with the same refit on all points and the never-worse check unless its
name ends in ``-nc`` (no check). Development harness, not part of the package.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import strecha_estimation as S  # noqa: E402


def network_outputs(model, pairs):
    import torch

    out = []
    for p in pairs:
        x1, x2, q = S.pts(p)
        h1 = np.linalg.solve(p["K1"], np.c_[x1, np.ones(len(x1))].T).T[:, :2]
        h2 = np.linalg.solve(p["K2"], np.c_[x2, np.ones(len(x2))].T).T[:, :2]
        f = np.mean([p["K1"][0, 0], p["K1"][1, 1], p["K2"][0, 0], p["K2"][1, 1]])
        x = torch.from_numpy(np.c_[h1, h2]).float()[None]
        t0 = time.perf_counter()
        with torch.inference_mode():
            o = model(x)
        ms = (time.perf_counter() - t0) * 1e3
        out.append(dict(h1=h1, h2=h2, th=1.0 / f, f=f, q=q, ms=ms,
                        scores=o.scores[0].double().numpy(), kept=o.kept[1][0].numpy(),
                        e_hat=o.E_hat[0].double().numpy()))
    return out


REFIT = {}


def run_variant(v, p, o):
    from bclfilter.pipeline import PipelineConfig
    from bclfilter.pipeline import acceptance as A
    from bclfilter.pipeline import refine as P

    cfg = PipelineConfig()

    if "/" in v:  # KIND:ITERS/rounds,loss,scale,keep
        v, r = v.split("/")
        a, b, c, d = r.split(",")
        REFIT.update(rounds=int(a), loss=b, scale=float(c), keep_if_worse=d == "1")
        mod = P

        class _P:
            def __getattr__(self, k):
                if k == "refit":
                    return lambda *x: mod.refit(*x, **REFIT)
                return getattr(mod, k)
        P = _P()
    from bclfilter.robust import PoseLibBackend

    kind, iters = v.split(":")
    check = not iters.endswith("-nc")
    iters = int(iters.replace("-nc", "")) or None  # 0: PoseLib's own bounds
    h1, h2, th = o["h1"], o["h2"], o["th"]
    n = len(h1)
    prob = np.clip(o["scores"], 0, 1)
    be = PoseLibBackend()
    if kind.startswith("kp-"):
        keep = S.adalam_idx(p, o["q"])
        if kind.endswith("-nohw"):  # as filter_matches: image size from the keypoints' extent
            from bclfilter.pipeline.prior import adalam_mask

            keep = adalam_mask(p["fi"][0], p["fj"][0], o["q"], p["fi"][1], p["fj"][1],
                               p["fi"][2], p["fj"][2], scores=S._scores(p))
            kind = kind[: -len("-nohw")]
        models = []
        if kind in ("kp-prefilter", "kp-second"):
            sel = np.flatnonzero(keep)
            e = be.estimate(h1[sel], h2[sel], th, max_iters=iters)
            if e.ok:
                models.append(P.refit(P.as_model(e), h1, h2, th, cfg))
        if kind in ("kp-order", "kp-second"):
            pr = prob + keep if kind == "kp-order" else prob  # AdaLAM-kept first
            top = np.argsort(-pr, kind="stable")[: max(n // 4, min(n, 400))]
            e = be.estimate(h1[top], h2[top], th, max_iters=iters)
            if e.ok:
                models.append(P.refit(P.as_model(e), h1, h2, th, cfg))
        if not models:
            return None, None
        m = min(models, key=lambda m: A.msac_score(m.E, h1, h2, th))
        return m.R, m.t
    if kind == "both":
        order = np.argsort(-prob, kind="stable")
        a = be.estimate(h1, h2, th, max_iters=iters, order=order)
        top = order[: max(n // 4, 5)]
        b = be.estimate(h1[top], h2[top], th, max_iters=iters)
        ms = [P.refit(P.as_model(e), h1, h2, th, cfg) for e in (a, b) if e.ok]
        if not ms:
            return None, None
        m = min(ms, key=lambda m: A.msac_score(m.E, h1, h2, th))
        return m.R, m.t
    if kind == "prosac":
        est = be.estimate(h1, h2, th, max_iters=iters, order=np.argsort(-prob, kind="stable"))
    elif kind == "plain":
        est = be.estimate(h1, h2, th, max_iters=iters)
    else:
        k = n // (2 if kind.startswith("top2") else 4)
        if kind.startswith("topk"):
            k = max(n // 4, min(n, 400))
        top = np.argsort(-prob, kind="stable")[:k]
        e = be.estimate(h1[top], h2[top], th, max_iters=iters,
                        order=np.arange(k) if kind.endswith("p") else None)
        est = e
    m = P.as_model(est)
    if est.ok:
        m = P.refit(m, h1, h2, th, cfg)
        if check and kind != "plain":
            why = P.ordering_uninformative(prob, A.verify(m.E, h1, h2, th), cfg)
            if why is not None:
                pl = be.estimate(h1, h2, th, max_iters=iters)
                if pl.ok:
                    other = P.refit(P.as_model(pl), h1, h2, th, cfg)
                    if A.msac_score(other.E, h1, h2, th) < A.msac_score(m.E, h1, h2, th):
                        m = other
    if m.E is None:
        return None, None
    if m.R is None:
        pose = P.pose_of(m, h1, h2, th, cfg)
        return pose if pose is not None else (None, None)
    return m.R, m.t


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--gaps", default="2,3,4")
    ap.add_argument("--match", default="nn")
    ap.add_argument("--variants", nargs="+", default=["prosac:1000"])
    ap.add_argument("--show-failures", action="store_true")
    args = ap.parse_args(argv)
    import cv2
    import torch

    from bclfilter import load_model
    from bclfilter.bench.metrics import pose_map
    from bclfilter.geometry import pose_error_deg

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    pairs = S.make_pairs([int(g) for g in args.gaps.split(",")], args.match)
    import pickle
    import tempfile

    cache = Path(tempfile.gettempdir()) / "bcl_strecha_sift" / f"net_{args.gaps}_{args.match}.pkl"
    if cache.is_file():
        outs = pickle.loads(cache.read_bytes())
    else:
        outs = network_outputs(load_model(), pairs)
        cache.write_bytes(pickle.dumps(outs))
    print(f"network {np.mean([o['ms'] for o in outs]):.0f} ms/pair", flush=True)
    for v in args.variants:
        errs, ms = [], []
        for p, o in zip(pairs, outs):
            t0 = time.perf_counter()
            R, t = run_variant(v, p, o)
            ms.append((time.perf_counter() - t0) * 1e3)
            errs.append(180.0 if R is None else float(max(pose_error_deg(R, t, p["R"], p["t"]))))
        e = np.array(errs)
        print(f"{v:22s} mAP5 {100 * pose_map(e, e)['mAP5']:5.1f} median {np.median(e):5.2f} "
              f"estimator {np.mean(ms):6.1f} ms/pair ({len(pairs)} pairs {args.match} gaps "
              f"{args.gaps})", flush=True)
        if args.show_failures:
            print("   >5 deg:", [(p["name"], round(x, 1)) for p, x in zip(pairs, errs) if x > 5])


if __name__ == "__main__":
    sys.exit(main())
