"""Smoke test of benchmarks/gather_ab.py: each variant runs under its own GATHER setting, the
setting is restored, and the table has a row per variant."""

from __future__ import annotations

import bclfilter.model.graph_conv as gc
from script_helpers import benchmark_script


def test_variants_run_under_their_own_setting_and_restore_it():
    with benchmark_script("gather_ab") as ab:
        seen = []
        times = ab.timed_variants({v: (lambda: seen.append(gc.GATHER)) for v in ab.VARIANTS}, 2)
    assert seen == list(ab.VARIANTS) * 3                 # warm-up + 2 rounds, interleaved
    assert set(times) == set(ab.VARIANTS) and all(t >= 0 for t in times.values())
    assert gc.GATHER == "embedding_bag"


def test_main_prints_a_row_per_variant(capsys):
    with benchmark_script("gather_ab") as ab:
        ab.main(["--n", "64", "--batch", "2", "--eval-n", "80", "--repeats", "1",
                 "--precision", "fp32"])
    out = capsys.readouterr().out
    for v in ("index_select", "embedding_bag", "speed-up"):
        assert any(line.startswith(f"| {v} |") for line in out.splitlines()), v
