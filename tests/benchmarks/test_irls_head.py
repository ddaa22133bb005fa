"""benchmarks/irls_head.py: variant names give the right thresholds; the table counts right."""

from __future__ import annotations

import numpy as np
import pytest

from tests.benchmarks.helpers import benchmark_script

pytestmark = pytest.mark.slow  # a one-off benchmark script's test


def test_irls_head_variants_parse_and_tabulate():
    with benchmark_script("irls_head") as ih:
        assert ih.thresholds("none") == []
        assert ih.thresholds("const:1e-6:3") == [1e-6] * 3
        ths = ih.thresholds("anneal:1e-4:1e-7:4")
        assert len(ths) == 4 and np.isclose(ths[0], 1e-4) and np.isclose(ths[-1], 1e-7)
        assert np.isclose(ths[1], 1e-5)
        try:
            ih.thresholds("anneal:1e-4:3")
        except ValueError as exc:
            assert "anneal:TH0:TH1:K" in str(exc)
        else:
            raise AssertionError("a malformed variant must be refused")
        text = ih.table([{"none": 3.0, "x": 30.0}, {"none": 12.0, "x": 1.0}], "t")
    assert "| none | 50.0 | 50.0 | 100.0 | 7.50 |" in text and "| x | 50.0 | 50.0 | 50.0 |" in text
