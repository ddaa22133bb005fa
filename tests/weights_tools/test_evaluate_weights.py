import json

from weights_tools.evaluate_weights import _jobs, compare, compare_v3, summarise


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
    jobs = dict(_jobs("v2", tmp_path))
    assert set(jobs) == {"synthetic-v1", "rendered-v1", "strecha_gaps234_nn",
                         "strecha_gaps234_ratio", "strecha_gaps56_nn"}
    for stem in ("synthetic-v1", "rendered-v1"):
        cmd = jobs[stem]
        assert cmd[cmd.index("--weights") + 1] == "v2"
    assert "bcl,default" in jobs["rendered-v1"] and "default" in jobs["synthetic-v1"]
    assert "network,network-pipeline,default,default-kp" in jobs["strecha_gaps234_ratio"]


def test_mcnemar_exact_known_values():
    import pytest

    from weights_tools.evaluate_weights import mcnemar_exact
    a = [True] * 10 + [False] * 7 + [True] * 50
    b = [False] * 10 + [True] * 7 + [True] * 50
    only_a, only_b, p = mcnemar_exact(a, b)
    assert (only_a, only_b) == (10, 7)
    assert p == pytest.approx(0.6291, abs=1e-4)      # binomial test of 7 in 17 at 0.5
    assert mcnemar_exact([False] * 5, [True] * 5)[2] == pytest.approx(2 / 32)
    assert mcnemar_exact([True, False], [True, False]) == (0, 0, 1.0)
    with pytest.raises(ValueError, match="differ in length"):
        mcnemar_exact([True], [True, False])


def test_compare_reports_the_paired_test_of_a_worse_row(tmp_path):
    from weights_tools.evaluate_weights import pair_successes

    def write(out, errs5, errs10):  # pose error per pair (rotation; translation 0.1 deg)
        out.mkdir()
        res = {"results": {"default": {}}, "per_pair": {"default": []}}
        for bucket, errs in (("5%", errs5), ("10%", errs10)):
            res["results"]["default"][bucket] = {
                "num_pairs": len(errs), "mAP5": sum(e < 5 for e in errs) / len(errs),
                "median_err_R": 1.0}
            res["per_pair"]["default"] += [{"err_R": e, "err_t": 0.1, "bucket": bucket}
                                           for e in errs]
        (out / "synthetic-v1.json").write_text(json.dumps(res))
        (out / "rendered-v1.json").write_text(json.dumps({"results": {}}))
        (out / "summary.json").write_text(json.dumps({"rows": summarise(out)}))

    a5 = [1.0] * 12 + [9.0] * 8
    b5 = [9.0] * 3 + [1.0] * 8 + [9.0] * 1 + [1.0] * 2 + [9.0] * 6   # 10 of 20, 4 / 2 discordant
    write(tmp_path / "a", a5, [9.0] * 20)
    write(tmp_path / "b", b5, [9.0] * 20)
    assert pair_successes(tmp_path / "a", "synthetic-v1 default 5%") == [True] * 12 + [False] * 8
    text, ok = compare(tmp_path / "a", tmp_path / "b")
    assert not ok                                     # 10 of 20 vs 12 of 20: strict rule fails
    assert "| -10.0 WORSE | yes | 4 / 2, p 0.69 |" in text
    assert "all within paired noise (p >= 0.05)" in text
    assert "only A 4, only B 2, p 0.688" in text and text.endswith("p < 0.05): FAIL")
    # the same worse bucket, but B solves 20 more pairs elsewhere: noise-aware rule passes
    write(tmp_path / "c", b5, [1.0] * 20)
    text, ok = compare(tmp_path / "a", tmp_path / "c")
    assert not ok and "only A 4, only B 22" in text and text.endswith("p < 0.05): PASS")
    # pose error is max(rotation, translation): a large translation error is a failure
    res = json.loads((tmp_path / "a" / "synthetic-v1.json").read_text())
    res["per_pair"]["default"][0]["err_t"] = 90.0
    (tmp_path / "a" / "synthetic-v1.json").write_text(json.dumps(res))
    assert pair_successes(tmp_path / "a", "synthetic-v1 default 5%")[0] is False


def test_measure_reruns_only_the_named_jobs_and_records_it(tmp_path, monkeypatch):
    import sys

    import pytest

    import weights_tools.evaluate_weights as ev

    _write(tmp_path / "a", 0.31, 0.05, 98.3)
    (tmp_path / "a" / "summary.json").write_text(json.dumps(
        {"rows": summarise(tmp_path / "a"), "seconds": {"strecha_gaps234_nn": 9.0},
         "when": "first"}))
    writer = ("import json, sys; p = sys.argv[sys.argv.index('--json') + 1]; "
              "json.dump({'network': {'mAP5': 55.0, 'median': 2.0, 'errs': [2.0] * 60}}, "
              "open(p, 'w'))")
    fake = [("synthetic-v1", [sys.executable, "-c", "raise SystemExit(3)"]),
            ("strecha_gaps234_nn", [sys.executable, "-c", writer])]
    monkeypatch.setattr(ev, "_jobs", lambda weights, out, heldout=None: fake)
    summary = ev.measure("v2", tmp_path / "a", only=["strecha_gaps234_nn"])   # not the failing one
    assert summary["rows"]["strecha_gaps234_nn network"]["mAP5"] == 55.0
    assert "strecha_gaps234_nn default" not in summary["rows"]     # the file was rewritten
    assert summary["rows"]["synthetic-v1 default 5%"]["mAP5"] == 31.0   # the others kept
    assert summary["when"] == "first" and summary["rerun"][0]["jobs"] == ["strecha_gaps234_nn"]
    from bclfilter.weights import SHIPPED, load_state_dict, resolve_weights

    # the shipped name is recorded with the file it resolved to and that file's tensor digest
    assert summary["file"].endswith(SHIPPED["v2"])
    assert summary["sha256"] == load_state_dict(resolve_weights("v2"))[1]["sha256"]
    assert json.loads((tmp_path / "a" / "summary.json").read_text()) == summary
    with pytest.raises(ValueError, match="unknown job"):
        ev.measure("v2", tmp_path / "a", only=["strecha_gaps99"])


def test_measure_into_a_new_directory_with_only_some_jobs(tmp_path, monkeypatch):
    """--jobs into an empty --out: the summary holds the rows of the files written so far
    (the bench suites' files are not there yet), not a crash after the measurements."""
    import sys

    import weights_tools.evaluate_weights as ev

    writer = ("import json, sys; p = sys.argv[sys.argv.index('--json') + 1]; "
              "json.dump({'network': {'mAP5': 80.0, 'median': 1.0, 'errs': [1.0] * 60}}, "
              "open(p, 'w'))")
    monkeypatch.setattr(ev, "_jobs", lambda weights, out, heldout=None: [
        ("synthetic-v1", [sys.executable, "-c", "raise SystemExit(3)"]),
        ("strecha_gaps234_ratio", [sys.executable, "-c", writer])])
    summary = ev.measure("v2", tmp_path / "new", only=["strecha_gaps234_ratio"])
    assert list(summary["rows"]) == ["strecha_gaps234_ratio network"]
    assert json.loads((tmp_path / "new" / "summary.json").read_text()) == summary


def _write_v3(out, bcl_nn, bcl_ratio, default_nn, strecha_default=98.3, synth_default=0.31):
    """Two held-out scenes per style (the rule takes the mean over scenes)."""
    _write(out, synth_default, 0.05, strecha_default)
    for style, bcl, default in (("nn", bcl_nn, default_nn), ("ratio", bcl_ratio, 0.7)):
        res = {"results": {
            "bcl": {"lund": {"num_pairs": 40, "mAP5": bcl[0], "median_err_R": 3.0},
                    "watch": {"num_pairs": 40, "mAP5": bcl[1], "median_err_R": 3.0},
                    "all": {"num_pairs": 80, "mAP5": 0.0, "median_err_R": 3.0}},
            "default": {"lund": {"num_pairs": 40, "mAP5": default, "median_err_R": 1.0},
                        "watch": {"num_pairs": 40, "mAP5": default, "median_err_R": 1.0}}}}
        (out / f"heldout_{style}.json").write_text(json.dumps(res))
    (out / "summary.json").write_text(json.dumps({"rows": summarise(out)}))


def test_v3_rule_checks_the_heldout_means(tmp_path):
    _write_v3(tmp_path / "v2", (0.50, 0.30), (0.40, 0.40), 0.70)
    rows = json.loads((tmp_path / "v2" / "summary.json").read_text())["rows"]
    assert rows["heldout_nn bcl lund"]["mAP5"] == 50.0
    # network only +2.5 on NN (mean of +5 and 0), ratio -0.5: check 1 passes, all pass
    _write_v3(tmp_path / "b", (0.55, 0.30), (0.40, 0.39), 0.70)
    text, ok = compare_v3(tmp_path / "v2", tmp_path / "b")
    assert ok and "| 1 network only, held-out mean | PASS | NN +2.50, ratio -0.50 |" in text
    # +1.5 only: check 1 fails
    _write_v3(tmp_path / "c", (0.53, 0.30), (0.40, 0.40), 0.70)
    assert not compare_v3(tmp_path / "v2", tmp_path / "c")[1]
    # a better network, but the default path 1 point lower on the held-out scenes: check 2
    _write_v3(tmp_path / "d", (0.60, 0.40), (0.50, 0.50), 0.69)
    text, ok = compare_v3(tmp_path / "v2", tmp_path / "d")
    assert not ok and "| 2 default path, held-out mean | FAIL |" in text
    # Strecha 3 points lower: check 3; a generated bucket 2 points lower: check 4
    _write_v3(tmp_path / "e", (0.60, 0.40), (0.50, 0.50), 0.70, strecha_default=95.3)
    assert "| 3 Strecha rows | FAIL |" in compare_v3(tmp_path / "v2", tmp_path / "e")[0]
    _write_v3(tmp_path / "f", (0.60, 0.40), (0.50, 0.50), 0.70, synth_default=0.29)
    assert "| 4 generated buckets, default | FAIL |" in compare_v3(tmp_path / "v2",
                                                                   tmp_path / "f")[0]


def test_heldout_jobs_only_with_a_folder(tmp_path):
    assert not any(s.startswith("heldout") for s, _ in _jobs("v2", tmp_path))
    jobs = dict(_jobs("v3", tmp_path, heldout=tmp_path / "data"))
    assert "--ratio" not in jobs["heldout_nn"] and "0.8" in jobs["heldout_ratio"]
    assert f"images:{tmp_path / 'data'}" in jobs["heldout_nn"]
    assert "covisible" in jobs["heldout_ratio"] and "bcl,default" in jobs["heldout_nn"]
    disk = jobs["heldout_disk"]
    assert disk[disk.index("--features") + 1] == "disk" and "mutual" in disk
    assert "--ratio" not in disk and "2048" in disk
