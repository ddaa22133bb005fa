"""benchmarks/eight_point_bound.py: the ideal-weights bound is computed and tabulated right."""

from __future__ import annotations

import numpy as np
import torch

from bclfilter.geometry import essential_from_pose, weighted_eight_point
from script_helpers import benchmark_script


def test_ideal_weights_recover_an_exact_pose_and_the_table_counts_successes():
    with benchmark_script("eight_point_bound") as eb:
        # noiseless points: the eight-point on them gives the true pose
        rng = np.random.default_rng(0)
        X = rng.uniform([-1, -1, 4], [1, 1, 8], (60, 3))
        a = 0.1
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        t = np.array([1.0, 0.1, 0.2]) / np.linalg.norm([1.0, 0.1, 0.2])
        h1 = X[:, :2] / X[:, 2:]
        Y = X @ R.T + t
        h2 = Y[:, :2] / Y[:, 2:]
        x = torch.tensor(np.c_[h1, h2])[None]
        E = weighted_eight_point(x, torch.ones(1, 60, dtype=torch.float64))[0].numpy()
        assert eb.pose_error(E, h1, h2, np.ones(60, bool), R, t) < 1e-3
        E_gt = essential_from_pose(torch.tensor(R)[None], torch.tensor(t)[None])[0].numpy()
        assert abs(abs(np.sum(E / np.linalg.norm(E) * E_gt / np.linalg.norm(E_gt))) - 1) < 1e-6
        rows = [{"ideal": e, "_inliers_1px": 10.0, "_kept_inliers_1px": 5.0} for e in (1, 4, 9)]
        text = eb.table(rows, "t")
    assert "| ideal | 66.7 | 4.00 |" in text and "all N 10, kept N/4 5" in text
