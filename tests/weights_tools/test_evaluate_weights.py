import json

from weights_tools.evaluate_weights import _jobs, compare, summarise


def _write(out, default_5pct, network_5pct, strecha_default):
    out.mkdir()
    for suite in ("synthetic-v1", "rendered-v1"):
        res = {"results": {
            "bcl": {"5%": {"num_pairs": 100, "mAP5": network_5pct, "median_err_R": 9.0},
                    "all": {"num_pairs": 400, "mAP5": 0.1, "median_err_R": 9.0}},
            "default": {"5%": {"num_pairs": 100, "mAP5": default_5pct, "median_err_R": 1.0},
                        "40%": {"num_pairs": 0},
                        "all": {"num_pairs": 400, "mAP5": 0.5, "median_err_R": 1.0}}}}
        (out / f"{suite}.json").write_text(json.dumps(res))
    (out / "strecha_gaps234_nn.json").write_text(json.dumps(
        {"default": {"mAP5": strecha_default, "median": 0.1, "errs": [0.1] * 60},
         "network": {"mAP5": 10.0, "median": 30.0, "errs": [30.0] * 60}}))
    (out / "summary.json").write_text(json.dumps({"rows": summarise(out)}))


def test_summary_rows_and_the_shipping_rule(tmp_path):
    _write(tmp_path / "a", 0.31, 0.05, 98.3)
    rows = json.loads((tmp_path / "a" / "summary.json").read_text())["rows"]
    assert rows["synthetic-v1 default 5%"] == {"mAP5": 31.0, "median": 1.0, "pairs": 100}
    assert "synthetic-v1 default 40%" not in rows            # an empty bucket is no row
    assert rows["strecha_gaps234_nn network"]["pairs"] == 60
    # better network, same default paths: passes (network-only rows are not gated)
    _write(tmp_path / "b", 0.31, 0.01, 98.3)
    text, ok = compare(tmp_path / "a", tmp_path / "b")
    assert ok and "PASS" in text
    # one default bucket worse: fails, and the table says which row
    _write(tmp_path / "c", 0.30, 0.50, 100.0)
    text, ok = compare(tmp_path / "a", tmp_path / "c")
    assert not ok and "| synthetic-v1 default 5% | 31.0 / 1.00 | 30.0 / 1.00 | -1.0 WORSE" in text
    # a worse Strecha default row fails too
    _write(tmp_path / "d", 0.31, 0.05, 96.7)
    assert not compare(tmp_path / "a", tmp_path / "d")[1]


def test_jobs_pass_the_weights_to_every_bench_run(tmp_path):
    jobs = dict(_jobs("v1", tmp_path))
    assert set(jobs) == {"synthetic-v1", "rendered-v1", "strecha_gaps234_nn",
                         "strecha_gaps234_ratio", "strecha_gaps56_nn"}
    for stem in ("synthetic-v1", "rendered-v1"):
        cmd = jobs[stem]
        assert cmd[cmd.index("--weights") + 1] == "v1"
    assert "bcl,default" in jobs["rendered-v1"] and "default" in jobs["synthetic-v1"]
    assert "network,default,default-kp" in jobs["strecha_gaps234_ratio"]
