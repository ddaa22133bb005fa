"""Where a v2 training step's time goes, and what two speed-up ideas would buy.

The v2 target asks for 4x v1's training throughput in pairs per hour. This script measures one
training step of the v2 run (BCLNet at a checkpoint's config, batch B of the v2 mix, bfloat16
autocast, the paper's loss, backward, Adam) split into its phases, at fixed N per batch:

* ``draw``: ``sample_v2_batch`` (rendered pool pairs if ``--pool`` is given, else geometric and
  v1-replay pairs only) and the conversion to tensors;
* ``forward`` (``--precision``: bf16 autocast as the v2 run, or fp32 as v1 trained), of which
  ``knn``: the 16 k-NN searches of the grouped graph convolutions
  (wall time inside ``knn_graph``, the distance products and top-k);
* ``loss``, ``backward``, ``adam``.

``--knn-bf16`` also times the k-NN searches of one forward with the features in bfloat16
instead of float32 (the AMX units multiply bfloat16 several times faster) and reports how many
of the float32 neighbours each bfloat16 graph keeps: the cost of that idea in faithfulness.

Timings are wall-clock medians over ``--repeats`` steps after one warm-up step, one process,
``--threads`` torch threads; other jobs on the machine inflate them (say what ran beside).

    python benchmarks/train_step_profile.py --checkpoint runs/v2/last.pt --n 256,1000,2000 \
        --threads 1 --knn-bf16 --pool /work/cache/pool-train
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

import bclfilter.model.graph_conv as graph_conv
from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.model.precision import autocast
from weights_tools.data.mix import MixConfig, sample_v2_batch
from weights_tools.loss import BCLNetLoss

PHASES = ("draw", "forward", "knn", "loss", "backward", "adam", "step")


class KnnTimer:
    """Wraps ``graph_conv.knn_graph`` (the fast path's only k-NN entry) to add up its time."""

    def __init__(self):
        self.seconds = 0.0
        self._orig = graph_conv.knn_graph

    def __enter__(self):
        def timed(features, k):
            t = time.perf_counter()
            out = self._orig(features, k)
            self.seconds += time.perf_counter() - t
            return out
        graph_conv.knn_graph = timed
        return self

    def __exit__(self, *exc):
        graph_conv.knn_graph = self._orig


def load(checkpoint: str | None) -> BCLNet:
    if checkpoint is None:
        torch.manual_seed(0)
        return BCLNet(BCLNetConfig(eight_point="conditioned")).train()
    ck = torch.load(checkpoint, map_location="cpu", weights_only=True)
    model = BCLNet(BCLNetConfig.from_dict(ck["config"])).train()
    model.load_state_dict({k: v.float() if v.is_floating_point() else v
                           for k, v in ck["model"].items()})
    return model


def profile_n(model, n: int, batch: int, repeats: int, pool, rng, precision: str = "bf16"
              ) -> dict:
    from weights_tools.train import to_tensors

    loss_fn = BCLNetLoss(essential_start=0)
    optim = torch.optim.Adam(model.parameters(), lr=1e-5)
    rows = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        xs, ys, virt = to_tensors(sample_v2_batch(rng, batch, MixConfig(n_range=(n, n),
                                                                        v1_share=0.25), pool),
                                  torch.device("cpu"))
        t1 = time.perf_counter()
        with KnnTimer() as knn, autocast(precision, torch.device("cpu")):
            out = model(xs)
        t2 = time.perf_counter()
        loss, _ = loss_fn(out, ys, virt, 1000)
        t3 = time.perf_counter()
        loss.backward()
        t4 = time.perf_counter()
        optim.step()
        optim.zero_grad(set_to_none=True)
        t5 = time.perf_counter()
        if i:  # the first step warms up allocator and kernels
            rows.append({"draw": t1 - t0, "forward": t2 - t1, "knn": knn.seconds,
                         "loss": t3 - t2, "backward": t4 - t3, "adam": t5 - t4,
                         "step": t5 - t0})
    return {k: statistics.median(r[k] for r in rows) for k in PHASES}


def knn_bf16_check(model, n: int, batch: int, pool, rng) -> dict:
    """Time and neighbour agreement of the 16 k-NN searches of one forward, float32 vs bf16."""
    from weights_tools.train import to_tensors

    inputs = []
    hooks = [m.register_forward_pre_hook(
        lambda mod, inp: inputs.append((inp[0].detach().float().clone(), mod.k)))
        for m in model.modules() if isinstance(m, graph_conv.GroupedGraphConv)]
    xs, _, _ = to_tensors(sample_v2_batch(rng, batch, MixConfig(n_range=(n, n), v1_share=0.25),
                                          pool), torch.device("cpu"))
    with torch.no_grad(), autocast("bf16", torch.device("cpu")):
        model(xs)
    for h in hooks:
        h.remove()
    t32 = t16 = 0.0
    agree = []
    for f, k in inputs:
        t = time.perf_counter()
        a = graph_conv.knn_indices_chunked(f, k)
        t32 += time.perf_counter() - t
        t = time.perf_counter()
        b = graph_conv.knn_indices_chunked(f.bfloat16(), k)
        t16 += time.perf_counter() - t
        agree.append(float((a.unsqueeze(-1) == b.unsqueeze(-2)).any(-1).float().mean()))
    return {"fp32_s": t32, "bf16_s": t16, "agreement": agree}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="a training checkpoint or weights file (default: random "
                   "init, conditioned eight-point)")
    p.add_argument("--n", default="256,1000,2000", help="comma-separated N per batch")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--precision", default="bf16", help="comma-separated: bf16 (the v2 run's "
                   "step), fp32 (v1's); each N is timed in each, side by side")
    p.add_argument("--pool", type=Path, help="a rendered pool directory (else no rendered pairs)")
    p.add_argument("--knn-bf16", action="store_true", help="also the bf16 k-NN check (at max N)")
    p.add_argument("--seed", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    pool = None
    if args.pool is not None:
        from weights_tools.data.pool import PoolReader
        pool = PoolReader(args.pool)
        pool.refresh()
    model = load(args.checkpoint)
    rng = np.random.default_rng(args.seed)
    ns = [int(v) for v in args.n.split(",")]
    precisions = args.precision.split(",")
    print(f"training step of batch {args.batch}, {args.threads} thread(s), median of "
          f"{args.repeats} steps, seconds")
    print("| N | precision | " + " | ".join(PHASES) + " | k-NN share of the step | pairs/h |")
    print("|---" * (len(PHASES) + 4) + "|")
    for n in ns:
        for prec in precisions:
            r = profile_n(model, n, args.batch, args.repeats, pool, rng, prec)
            print(f"| {n} | {prec} | " + " | ".join(f"{r[k]:.3f}" for k in PHASES)
                  + f" | {r['knn'] / r['step']:.0%} | {args.batch / r['step'] * 3600:,.0f} |",
                  flush=True)
    if args.knn_bf16:
        c = knn_bf16_check(model, max(ns), args.batch, pool, rng)
        print(f"\nk-NN of one forward at N = {max(ns)}: float32 {c['fp32_s']:.3f} s, bfloat16 "
              f"{c['bf16_s']:.3f} s ({c['fp32_s'] / c['bf16_s']:.2f}x); share of the float32 "
              f"neighbours kept per search: min {min(c['agreement']):.3f}, median "
              f"{statistics.median(c['agreement']):.3f}, max {max(c['agreement']):.3f}")


if __name__ == "__main__":
    main()
