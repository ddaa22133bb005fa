"""benchmarks/forward_width.py: one row per width, parameters falling with the width."""

from __future__ import annotations

import re

import pytest

from tests.benchmarks.helpers import benchmark_script

pytestmark = pytest.mark.slow


def test_prints_a_row_per_width_against_the_widest(capsys):
    with benchmark_script("forward_width") as fw:
        assert fw.main(["--n", "64", "--threads", "1", "--repeats", "1",
                        "--widths", "64,32"]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\| (\d+) \| ([\d,]+) \| (\d+) \| ([\d.]+)x \|$", out, re.M)
    assert [r[0] for r in rows] == ["64", "32"]
    params = [int(r[1].replace(",", "")) for r in rows]
    assert params[0] > 2 * params[1]               # roughly quadratic in the width
    assert rows[0][3] == "1.00"                    # the widest is the reference
