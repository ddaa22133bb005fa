"""benchmarks/train_flops.py: the step's counted work includes the backward, grows with N, and
the run-average bound integrates the per-N work over a log-uniform N."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from bclfilter.model import BCLNet, BCLNetConfig
from tests.benchmarks.helpers import benchmark_script

pytestmark = pytest.mark.slow  # a one-off benchmark script's test


@pytest.fixture(scope="module")
def flops():
    with benchmark_script("train_flops") as module:
        yield module


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return BCLNet(BCLNetConfig(eight_point="conditioned")).train()


def test_step_counts_backward_and_grows_with_n(flops, model):
    rng = np.random.default_rng(0)
    step64 = flops.step_flops(model, 64, 2, rng)
    step128 = flops.step_flops(model, 128, 2, rng)
    with FlopCounterMode(display=False) as c:
        model(torch.randn(2, 64, 4))
    forward64 = c.get_total_flops()
    # a product's backward costs two products: forward + backward is about 3x the forward
    assert 2.5 * forward64 < step64 < 3.5 * forward64
    assert 1.6 * step64 < step128 < 2.6 * step64


def test_log_uniform_mean_of_linear_work(flops):
    lo, hi, c, rate = 256, 2000, 2e7, 10.0            # work c * N flops, rate in GFLOP/s
    ns = [256, 1000, 2000]
    s = flops.mean_seconds_per_pair(ns, [c * n for n in ns], rate, (lo, hi))
    mean_n = (hi - lo) / math.log(hi / lo)           # E[N] for N log-uniform in [lo, hi]
    assert s == pytest.approx(c * mean_n / (rate * 1e9), rel=0.01)


def test_mm_rates_cover_both_precisions(flops):
    r = flops.mm_rates(budget_s=0.05)
    assert {k.split()[0] for k in r} == {"fp32", "bf16"} and len(r) == 6
    assert all(math.isfinite(v) and v > 0 for v in r.values())
