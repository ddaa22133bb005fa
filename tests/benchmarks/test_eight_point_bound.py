"""benchmarks/eight_point_bound.py: the ideal-weights bound is computed and tabulated right."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bclfilter.geometry import essential_from_pose, weighted_eight_point
from tests.benchmarks.helpers import benchmark_script
from tests.helpers import normalized_scene

pytestmark = pytest.mark.slow  # a one-off benchmark script's test


def test_ideal_weights_recover_an_exact_pose_and_the_table_counts_successes():
    with benchmark_script("eight_point_bound") as eb:
        # noiseless points: the eight-point on them gives the true pose
        R, t, h1, h2 = normalized_scene(np.random.default_rng(0), 60)
        x = torch.tensor(np.c_[h1, h2])[None]
        E = weighted_eight_point(x, torch.ones(1, 60, dtype=torch.float64))[0].numpy()
        assert eb.pose_error(E, h1, h2, np.ones(60, bool), R, t) < 1e-3
        E_gt = essential_from_pose(torch.tensor(R)[None], torch.tensor(t)[None])[0].numpy()
        assert abs(abs(np.sum(E / np.linalg.norm(E) * E_gt / np.linalg.norm(E_gt))) - 1) < 1e-6
        rows = [{"ideal": e, "_inliers_1px": 10.0, "_kept_inliers_1px": 5.0} for e in (1, 4, 9)]
        text = eb.table(rows, "t")
    assert "| ideal | 66.7 | 4.00 |" in text and "all N 10, kept N/4 5" in text
