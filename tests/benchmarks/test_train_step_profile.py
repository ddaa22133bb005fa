"""Smoke test of benchmarks/train_step_profile.py: the phases it times add up to the step, the
k-NN timer sees the graph convolutions' searches, and the bf16 check compares real graphs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.benchmarks.helpers import benchmark_script

pytestmark = pytest.mark.slow  # a one-off benchmark script's test


@pytest.fixture(scope="module")
def prof():
    with benchmark_script("train_step_profile") as module:
        yield module


def test_phases_add_up_and_knn_is_timed(prof):
    torch.manual_seed(0)
    model = prof.load(None)
    r = prof.profile_n(model, 96, 2, 1, None, np.random.default_rng(0), "fp32")
    assert set(r) == set(prof.PHASES)
    parts = r["draw"] + r["forward"] + r["loss"] + r["backward"] + r["adam"]
    assert r["step"] == pytest.approx(parts, rel=1e-6)
    assert 0 < r["knn"] < r["forward"]
    import bclfilter.model.graph_conv as gc
    assert gc.knn_graph is prof.KnnTimer()._orig          # the timer put the original back


def test_knn_bf16_check_reports_each_search(prof):
    model = prof.load(None)
    c = prof.knn_bf16_check(model, 96, 2, None, np.random.default_rng(1))
    assert len(c["agreement"]) == 16                      # 2 modules x 8 graph convolutions
    assert all(0.0 <= a <= 1.0 for a in c["agreement"]) and c["fp32_s"] > 0


def test_main_prints_one_row_per_n_and_precision(prof, capsys):
    prof.main(["--n", "64,80", "--batch", "2", "--repeats", "1", "--precision", "fp32,bf16"])
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| 64 |")
            or ln.startswith("| 80 |")]
    assert [r.split("|")[2].strip() for r in rows] == ["fp32", "bf16", "fp32", "bf16"]
