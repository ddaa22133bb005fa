"""How many pairs per hour this CPU's arithmetic allows for a v2 training step: a roofline.

Issue 10 asks for 64,000 training pairs per hour, 4x v1's 16,000. This script asks how much
of that gap code could ever close on the machine at hand. It counts the floating-point work
of one training step and divides the machine's measured matrix-product rate by it:

* **work**: ``torch.utils.flop_counter.FlopCounterMode`` around the forward, the paper's loss
  and the backward of the v2 run's network (conditioned eight-point), batch B of generated
  pairs at each N. Only matrix products and convolutions are counted: the k-NN's distance
  products are among them, its top-k and the gathers are not. So the count is a lower bound
  on the step's work.
* **rate**: float32 (and bfloat16) ``torch.mm`` in GFLOP/s on one thread, for the 1x1 conv
  shape that dominates the network (128 x 128 weights times 128 x (B*N) features) and
  for 1024^3.
* **bound**: ``procs * rate / work per pair``, in pairs per hour at each N and averaged
  over the run's N distribution (log-uniform in ``--n-range``, mean time per pair).

If the bound is below the target, no code change on this CPU reaches the target in that
precision, and it takes faster arithmetic (AMX bfloat16, a GPU).

    python benchmarks/train_flops.py --n 256,512,1000,2000 --n-range 256 2000 --procs 2
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from bclfilter.data.mix import MixConfig, sample_v2_batch
from bclfilter.loss import BCLNetLoss
from bclfilter.model import BCLNet, BCLNetConfig


def step_flops(model: BCLNet, n: int, batch: int, rng: np.random.Generator) -> int:
    """Counted FLOPs of forward + loss + backward for one batch of ``batch`` pairs at ``n``."""
    from weights_tools.train import to_tensors

    xs, ys, virt = to_tensors(sample_v2_batch(rng, batch, MixConfig(n_range=(n, n),
                                                                    v1_share=0.5), None),
                              torch.device("cpu"))
    loss_fn = BCLNetLoss(essential_start=0)
    model.zero_grad(set_to_none=True)
    with FlopCounterMode(display=False) as counter:
        out = model(xs)
        loss, _ = loss_fn(out, ys, virt, 1000)
        loss.backward()
    return int(counter.get_total_flops())


def mm_rate(m: int, k: int, n: int, dtype: torch.dtype, seconds: float = 2.0) -> float:
    """GFLOP/s of ``(m, k) @ (k, n)`` in ``dtype`` on the current thread count."""
    a = torch.randn(m, k).to(dtype)
    b = torch.randn(k, n).to(dtype)
    torch.mm(a, b)
    reps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        torch.mm(a, b)
        reps += 1
    return 2.0 * m * k * n * reps / (time.perf_counter() - t0) / 1e9


def mean_seconds_per_pair(ns: list[int], per_pair_flops: list[float], rate: float,
                          n_range: tuple[int, int]) -> float:
    """Mean arithmetic time per pair with N log-uniform in ``n_range``: the counted FLOPs
    interpolated linearly in N between the measured ``ns`` (extrapolated at the ends)."""
    grid = np.exp(np.linspace(math.log(n_range[0]), math.log(n_range[1]), 200))
    flops = np.interp(grid, ns, per_pair_flops,
                      left=per_pair_flops[0] * grid[0] / ns[0],
                      right=per_pair_flops[-1] * grid[-1] / ns[-1])
    return float(np.mean(flops)) / (rate * 1e9)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", default="256,512,1000,2000", help="comma-separated N per batch")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--procs", type=int, default=2, help="processes of one thread each")
    p.add_argument("--n-range", type=int, nargs=2, default=(256, 2000))
    p.add_argument("--target", type=float, default=64_000, help="pairs per hour")
    p.add_argument("--seed", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ns = sorted(int(v) for v in args.n.split(","))
    torch.manual_seed(0)
    model = BCLNet(BCLNetConfig(eight_point="conditioned")).train()
    rng = np.random.default_rng(args.seed)

    per_pair = [step_flops(model, n, args.batch, rng) / args.batch for n in ns]
    cols = args.batch * 1000
    rates = {
        "fp32 128x128 @ 128x(B*1000)": mm_rate(128, 128, cols, torch.float32),
        "fp32 1024^3": mm_rate(1024, 1024, 1024, torch.float32),
        "bf16 128x128 @ 128x(B*1000)": mm_rate(128, 128, cols, torch.bfloat16),
        "bf16 1024^3": mm_rate(1024, 1024, 1024, torch.bfloat16),
    }
    print(f"one thread per process, {args.procs} process(es), batch {args.batch}")
    print("\n| matrix product | GFLOP/s (one thread) |\n|---|---|")
    for name, r in rates.items():
        print(f"| {name} | {r:,.1f} |")
    best32 = max(rates["fp32 128x128 @ 128x(B*1000)"], rates["fp32 1024^3"])
    best16 = max(rates["bf16 128x128 @ 128x(B*1000)"], rates["bf16 1024^3"])
    print("\n| N | counted GFLOP per pair (fwd+loss+bwd) | fp32 bound pairs/h | "
          "bf16 bound pairs/h |\n|---|---|---|---|")
    for n, f in zip(ns, per_pair):
        print(f"| {n} | {f / 1e9:.2f} | {args.procs * best32 * 1e9 / f * 3600:,.0f} | "
              f"{args.procs * best16 * 1e9 / f * 3600:,.0f} |")
    lo, hi = args.n_range
    for name, rate in (("fp32", best32), ("bf16", best16)):
        s = mean_seconds_per_pair(ns, per_pair, rate, (lo, hi))
        bound = args.procs * 3600 / s
        print(f"\n{name}: N log-uniform in {lo}-{hi}: bound {bound:,.0f} pairs/h "
              f"({bound / args.target:.2f}x the {args.target:,.0f} target)")


if __name__ == "__main__":
    main()
