"""bclfilter.bench.speed: the pieces that need no worker process (planning, skipping, the
timing loop), and its --quick mode end to end (one worker process: slow)."""

from __future__ import annotations

import json
import os

import pytest

from bclfilter.bench import speed


@pytest.mark.slow
def test_quick_run_writes_table_and_json(tmp_path, capsys):
    out = tmp_path / "speed.md"
    assert speed.main(["--quick", "--out", str(out)]) == 0
    md = out.read_text()
    assert capsys.readouterr().out == md
    assert "| mode | N | B | threads | reference ms | fast ms | speed-up |" in md
    for n in (200, 400):
        row = next(line for line in md.splitlines() if line.startswith(f"| forward | {n} | 1 |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert float(cells[4]) > 0 and float(cells[5]) > 0         # both impls timed
        assert cells[6].endswith("x") and cells[8] != "-"           # speed-up, fast / limit
    assert any(line.startswith("| fwd+bwd | 200 | 2 |") for line in md.splitlines())
    assert "failed" not in md.lower()

    doc = json.loads(out.with_suffix(".json").read_text())
    flops = doc["flops"]
    ref, fast = flops["forward"]["reference"], flops["forward"]["fast"]
    # Both paths do the same k-NN distance products (16 x 2 N_i^2 C); the fast path less rest.
    assert ref["knn"] == fast["knn"] == speed.knn_flops_analytic(flops["at_n"])
    assert 0 < fast["total"] < ref["total"]
    assert set(flops["fast_per_n"]) == {"200", "400"}
    assert flops["train"]["fast"]["total"] > fast["total"]
    assert doc["matmul"]["1"]["square"]["gflops_per_s"] > 0
    for row in doc["rows"]:
        for impl in ("reference", "fast"):
            # --quick shares one worker process, whose high-water mark is only approximately
            # reset between measurements, so only plausibility is checked here.
            assert row[impl]["peak_rss"] > 0 and row[impl]["base_rss"] > 0


def test_time_runs_stops_at_budget():
    now = [0.0]

    def clock():
        return now[0]

    def step():
        now[0] += 4.0                                                # each run takes 4 s
    res = speed._time_runs(step, warmup=3, repeats=10, budget_s=10.0, clock=clock)
    assert res["warmup_runs"] == 2                                   # 8 s > budget / 2
    assert res["runs"] == 3 and res["ms"] == 4000.0                  # 12 s >= budget
    res = speed._time_runs(step, warmup=0, repeats=1, budget_s=0.0, clock=clock)
    assert res["runs"] == 1 and res["warmup_runs"] == 0


def test_plan_skips_what_does_not_fit():
    args = speed.build_parser().parse_args(
        ["--sizes", "500,8000", "--batches", "8", "--threads", "1,1", "--max-mem-gb", "3",
         "--no-train", "--no-cuda", "--large", "50000"])
    cfg = speed._resolve(args)
    assert cfg["threads"] == [1]
    specs, skipped = speed._plan(cfg)
    ids = {s["id"] for s in specs}
    assert {"flops", "matmul/1", "large", "forward/fast/8000/8/1",
            "forward/reference/500/8/1"} <= ids
    assert [s["id"] for s in skipped] == ["forward/reference/8000/8/1"]
    # B = 8, N = 8000: the three N x N distance matrices alone are 6 GB.
    assert speed.estimate_memory("reference", "forward", 8000, 8) > 6e9
    assert speed.estimate_memory("fast", "forward", 50000, 1) < 4e9


def test_threads_parse_all():
    assert speed._parse_threads("2,all")[-1] == (os.cpu_count() or 1)
    assert speed._parse_threads("all,all") == [os.cpu_count() or 1]
