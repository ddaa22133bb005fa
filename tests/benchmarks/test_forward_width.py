"""benchmarks/forward_width.py: one row per width and graph, parameters falling with the
width and not depending on the graph."""

from __future__ import annotations

import re

import pytest

from tests.benchmarks.helpers import benchmark_script

pytestmark = pytest.mark.slow


def test_prints_a_row_per_width_and_graph_against_the_first(capsys):
    with benchmark_script("forward_width") as fw:
        assert fw.main(["--n", "64", "--threads", "1", "--repeats", "1",
                        "--widths", "64,32", "--graphs", "per_conv,shared"]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\| (\d+) \| (\w+) \| ([\d,]+) \| (\d+) \| ([\d.]+)x \|$", out, re.M)
    assert [(r[0], r[1]) for r in rows] == [("64", "per_conv"), ("64", "shared"),
                                            ("32", "per_conv"), ("32", "shared")]
    params = [int(r[2].replace(",", "")) for r in rows]
    assert params[0] == params[1] and params[2] == params[3]   # the graph has no parameters
    assert params[0] > 2 * params[2]               # roughly quadratic in the width
    assert rows[0][4] == "1.00"                    # the first is the reference
