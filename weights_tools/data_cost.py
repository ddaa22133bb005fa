"""Measure what training data v2 costs to make: CPU-seconds per pair, per source.

    nice -n 5 python -m weights_tools.data_cost --geo-pairs 40 --rendered-pairs 8

Geometric pairs (bclfilter.data.mix, every scenario and style) are timed at N = 256, 1000 and
4000; rendered pool pairs (bclfilter.data.pool, variant v2: render two views, SIFT, NN
matching) one by one. Times are CPU-seconds of this process (``time.process_time``), so other
jobs on the machine inflate them less than wall time; one thread (OMP / OpenCV / torch).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m weights_tools.data_cost",
                                description=__doc__.splitlines()[0])
    p.add_argument("--geo-pairs", type=int, default=40, help="geometric pairs per N")
    p.add_argument("--rendered-pairs", type=int, default=8)
    p.add_argument("--seed", type=int, default=123)
    a = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2
    import torch

    from bclfilter.data.mix import MixConfig, sample_v2_batch
    from bclfilter.data.pool import render_pool_pair

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    out: dict = {"geometric_cpu_s_per_pair": {}, "machine_load_1min": os.getloadavg()[0]}
    rng = np.random.default_rng(a.seed)
    sample_v2_batch(rng, 1, MixConfig(rendered_share=0.0), n=64)  # warm-up (imports, torch)
    for n in (256, 1000, 4000):
        t0 = time.process_time()
        sample_v2_batch(rng, a.geo_pairs, MixConfig(rendered_share=0.0), n=n)
        out["geometric_cpu_s_per_pair"][str(n)] = (time.process_time() - t0) / a.geo_pairs
    times, sizes, ms = [], [], []
    for k in range(a.rendered_pairs):
        t0 = time.process_time()
        rec = render_pool_pair(a.seed, k, "v2")
        times.append(time.process_time() - t0)
        sizes.append(int(rec["size"][0]))
        ms.append(len(rec["ys"]))
    out["rendered_v2_cpu_s_per_pair"] = float(np.mean(times))
    out["rendered_v2_pairs"] = [{"width": w, "matches": m, "cpu_s": round(t, 3)}
                                for w, m, t in zip(sizes, ms, times)]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
