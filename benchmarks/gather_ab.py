"""Side-by-side timing of the graph convolution's two gathers (``graph_conv.GATHER``).

The fast grouped graph convolution sums, for each neighbour group, the tap projections of its
members (:func:`bclfilter.model.graph_conv.group_sums`). ``"index_select"`` (the first
formulation) gathers the rows and sums them; ``"embedding_bag"`` (the default since) does both
in one op. This script times, for each, a v2 training step without the optimizer (bf16
autocast forward, the paper's loss, backward; batch B of the v1 generator at fixed N) and an
eval forward (no grad, batch 1), the two variants interleaved in one process so that machine
load hits both alike. Prints a markdown table (median of ``--repeats`` after one warm-up each).

    python benchmarks/gather_ab.py --checkpoint runs/v2/best.pt --n 1000 --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

import bclfilter.model.graph_conv as graph_conv
from bclfilter.data.mix import MixConfig, sample_v2_batch
from bclfilter.loss import BCLNetLoss
from bclfilter.model.precision import autocast

VARIANTS = ("index_select", "embedding_bag")


def timed_variants(fns: dict, repeats: int) -> dict[str, float]:
    """Median seconds of each callable, run interleaved: one warm-up each, then ``repeats``
    rounds of every variant in turn. ``fns`` maps a ``graph_conv.GATHER`` value to a callable."""
    times: dict[str, list[float]] = {v: [] for v in fns}
    saved = graph_conv.GATHER
    try:
        for rnd in range(repeats + 1):
            for variant, fn in fns.items():
                graph_conv.GATHER = variant
                t = time.perf_counter()
                fn()
                if rnd:
                    times[variant].append(time.perf_counter() - t)
    finally:
        graph_conv.GATHER = saved
    return {v: statistics.median(ts) for v, ts in times.items()}


def main(argv=None) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))   # its sibling script
    from train_step_profile import load
    from weights_tools.train import to_tensors

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=None, help="training checkpoint (default: random init)")
    p.add_argument("--n", type=int, default=1000, help="correspondences per pair, training step")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--eval-n", type=int, default=2000, help="correspondences, eval forward")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--precision", default="bf16", choices=("fp32", "bf16"))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    model = load(args.checkpoint)
    rng = np.random.default_rng(0)
    batch = sample_v2_batch(rng, args.batch, MixConfig(n_range=(args.n, args.n), v1_share=1.0),
                            None)
    xs, ys, virt = to_tensors(batch, torch.device("cpu"))
    loss_fn = BCLNetLoss(essential_start=0)
    cpu = torch.device("cpu")

    def train_step():
        model.train()
        with autocast(args.precision, cpu):
            out = model(xs)
        loss, _ = loss_fn(out, ys, virt, 1000)
        loss.backward()
        model.zero_grad(set_to_none=True)

    one = sample_v2_batch(rng, 1, MixConfig(n_range=(args.eval_n, args.eval_n), v1_share=1.0),
                          None)
    x_eval = to_tensors(one, cpu)[0]                                  # (1, N, 4)

    def eval_forward():
        model.eval()
        with torch.no_grad(), autocast(args.precision, cpu):
            model(x_eval)

    train = timed_variants({v: train_step for v in VARIANTS}, args.repeats)
    evals = timed_variants({v: eval_forward for v in VARIANTS}, args.repeats)
    print(f"{args.precision}, {args.threads} thread(s), median of {args.repeats} "
          f"(interleaved, one warm-up each), seconds")
    print("| gather | training step fwd+loss+bwd (N %d, batch %d) | eval forward (N %d, batch 1) |"
          % (args.n, args.batch, x_eval.shape[1]))
    print("|---|---|---|")
    for v in VARIANTS:
        print(f"| {v} | {train[v]:.3f} | {evals[v]:.4f} |")
    print(f"| speed-up | {train['index_select'] / train['embedding_bag']:.2f}x | "
          f"{evals['index_select'] / evals['embedding_bag']:.2f}x |")


if __name__ == "__main__":
    main()
