"""Forward time of narrower BCLNets (random weights) against the official width, one process.

    python benchmarks/forward_width.py --n 2000 --threads 2 --repeats 5
    python benchmarks/forward_width.py --n 2000 --widths 128,32 --graphs per_conv,shared

Where a fast model could come from: the matrix products scale with the width C (C x C per
point, 2 N^2 C for the k-NN distances), but the k-NN top-k over N x N distances and the
gathers do not, so a narrower network saves less than its FLOPs suggest; ``--graphs shared``
adds the one-graph-per-module variant (``BCLNetConfig.graph``), which searches twice per
forward instead of sixteen times. Rows interleave (each repeat runs every model once) so that
drift in the machine's load hits all of them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bclfilter.model import BCLNet
from bclfilter.model.config import BCLNetConfig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--widths", default="128,64,32")
    p.add_argument("--knn", default="9,6", help="k of the two pruning modules")
    p.add_argument("--graphs", default="per_conv",
                   help="comma list of BCLNetConfig.graph settings (per_conv, shared)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    knn = tuple(int(v) for v in args.knn.split(","))
    models = {(c, g): BCLNet(BCLNetConfig(channels=c, knn=knn, graph=g)).eval()
              for c in (int(v) for v in args.widths.split(","))
              for g in args.graphs.split(",")}
    x = torch.randn(1, args.n, 4, generator=torch.Generator().manual_seed(0)) * 0.5
    times = {c: [] for c in models}
    with torch.inference_mode():
        for m in models.values():
            m(x)  # warm-up
        for _ in range(args.repeats):
            for c, m in models.items():
                t = time.perf_counter()
                m(x)
                times[c].append(time.perf_counter() - t)
    base = np.median(times[next(iter(models))])
    print(f"N = {args.n}, k = {knn}, {args.threads} threads, median of {args.repeats}\n")
    print("| channels | graph | parameters | forward ms | against the first |\n"
          "|---|---|---|---|---|")
    for (c, g), m in models.items():
        ms = 1000 * np.median(times[c, g])
        print(f"| {c} | {g} | {sum(q.numel() for q in m.parameters()):,} | {ms:.0f} "
              f"| {np.median(times[c, g]) / base:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
