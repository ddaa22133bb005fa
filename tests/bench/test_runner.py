"""Tests of the benchmark (bclfilter.bench.runner) on tiny suites."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from bclfilter.bench import runner as bench
from bclfilter.bench import suites
from bclfilter.robust import OpenCVBackend

pytest.importorskip("h5py")

try:
    import poselib  # noqa: F401

    HAVE_POSELIB = True
except ImportError:
    HAVE_POSELIB = False

BUCKETS = ["5%", "10%", "20%", "40%", "all"]


@pytest.fixture(autouse=True)
def _one_thread():
    # timings and speed: one thread each (OpenMP threads spinning against a busy machine can
    # make a forward 20x slower)
    threads, cv_threads = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    yield
    torch.set_num_threads(threads)
    cv2.setNumThreads(cv_threads)


@pytest.fixture(autouse=True)
def _env(tmp_path, monkeypatch):
    monkeypatch.setenv(suites.CACHE_ENV_VAR, str(tmp_path / "cache"))
    # no weights anywhere, even once shipped weights exist: the random-weights paths are tested
    monkeypatch.setenv("BCLFILTER_WEIGHTS", str(tmp_path / "no-weights.pt"))


@pytest.fixture(scope="module")
def tiny():
    return suites.load_suite("synthetic-tiny", limit=8, cache=False)  # 2 pairs per bucket


def pose_map5(records):
    e = np.maximum([r["err_R"] for r in records], [r["err_t"] for r in records])
    return float(np.mean(e < 5.0))


def test_run_bench_all_methods(tiny, random_model):
    methods = ["ransac", "magsac", *(["poselib"] if HAVE_POSELIB else []), "bcl", "bcl+magsac"]
    res = bench.run_bench(tiny, methods, model=random_model, random_weights=True)
    json.dumps(res)  # serialisable as is
    assert res["methods"] == methods and res["buckets"] == BUCKETS
    for m in methods:
        assert set(res["results"][m]) == set(BUCKETS)
        for b in BUCKETS:
            r = res["results"][m][b]
            assert r["num_pairs"] == (8 if b == "all" else 2)
            for k in ("mAP5", "mAP10", "mAP20", "AUC5", "AUC10", "AUC20", "precision",
                      "recall", "f1"):
                assert 0.0 <= r[k] <= 1.0
            assert r["ms_per_pair"] > 0 and r["failures"] >= 0
            recs = [q for q in res["per_pair"][m] if b == "all" or q["bucket"] == b]
            assert r["mAP5"] == pytest.approx(pose_map5(recs))  # the right pairs per bucket
            assert r["failures"] == sum(q["failed"] for q in recs)
    for m in ("bcl", "bcl+magsac"):
        assert res["labels"][m].startswith(bench.RANDOM_WEIGHTS_LABEL)
    assert res["labels"]["magsac"] == "cv2 USAC_MAGSAC"
    assert res["random_weights"] is True
    # every method saw the same pairs
    assert len({tuple(q["pair"] for q in res["per_pair"][m]) for m in methods}) == 1
    assert res["bucket_stats"]["40%"]["mean_nominal_ratio"] == pytest.approx(0.4, abs=0.01)
    text = bench.format_markdown(res)
    for b in BUCKETS:
        assert f"### bucket {b} (2 pairs" in text or f"### bucket {b} (8 pairs" in text
    assert text.count("| BCLNet (RANDOM WEIGHTS) |") == 5
    assert "WARNING" in text
    assert text.count("| cv2 RANSAC |") == 5


def test_network_only_matches_the_protocol_evaluation(tiny, random_model):
    from bclfilter.bench.evaluation import evaluate_pairs

    res = bench.run_bench(tiny, ["bcl"], model=random_model, random_weights=True)
    ref = evaluate_pairs(random_model, tiny.pairs, batch_size=1)  # batching moves near-ties
    for k in ("mAP5", "mAP20", "AUC20", "precision", "recall", "f1", "median_err_R"):
        assert res["results"]["bcl"]["all"][k] == pytest.approx(ref[k], abs=1e-6)


def test_a_raising_backend_is_a_failure_not_a_crash(tiny, monkeypatch):
    original = OpenCVBackend.estimate

    def flaky(self, x1, x2, threshold, **kw):
        if self.name == "USAC_MAGSAC":
            raise RuntimeError("solver exploded")
        return original(self, x1, x2, threshold, **kw)

    monkeypatch.setattr(OpenCVBackend, "estimate", flaky)
    res = bench.run_bench(tiny.pairs[:4], ["magsac", "ransac"], warmup=False)
    mag = res["results"]["magsac"]["all"]
    assert mag["failures"] == 4 and mag["mAP20"] == 0.0 and mag["median_err_R"] == 180.0
    assert mag["recall"] == 0.0
    assert res["errors"]["magsac"]["count"] == 4
    assert "RuntimeError: solver exploded" in res["errors"]["magsac"]["first"]
    assert "magsac" in res["errors"] and "ransac" not in res["errors"]
    assert res["results"]["ransac"]["all"]["failures"] < 4
    assert "Errors (recorded as failures)" in bench.format_markdown(res)


def test_frame_methods_need_keypoint_frames(tiny, random_model):
    res = bench.run_bench(tiny.pairs[:2], ["adalam+magsac", "default+kp"], model=random_model,
                          random_weights=True, warmup=False)
    for m in ("adalam+magsac", "default+kp"):
        assert res["results"][m]["all"]["failures"] == 2
        assert "needs keypoint frames" in res["errors"][m]["first"]
    assert "default+kp" not in bench.DEFAULT_METHODS and "default" in bench.DEFAULT_METHODS


def test_default_and_adalam_methods_on_real_images(random_model, tmp_path):
    from bclfilter.bench.suites import load_suite

    suite = load_suite("images:strecha-mini", gaps=2, limit=2, cache_directory=tmp_path)
    methods = ["default", "default+kp", "adalam+magsac", *(["adalam+poselib"]
                                                            if HAVE_POSELIB else [])]
    res = bench.run_bench(suite, methods, model=random_model, random_weights=True,
                          warmup=False)
    for m in methods:
        r = res["results"][m]["all"]
        assert r["num_pairs"] == 2 and r["failures"] == 0, res["errors"].get(m)
    # AdaLAM keeps a subset: its inliers are a subset of the putative matches
    for q in res["per_pair"]["adalam+magsac"]:
        assert 0 < q["num_inliers"] <= max(len(p.xs) for p in suite.pairs)


def test_run_bench_rejects_bad_calls(tiny):
    with pytest.raises(ValueError, match="unknown method"):
        bench.run_bench(tiny, ["nope"])
    with pytest.raises(ValueError, match="need a BCLNet model"):
        bench.run_bench(tiny, ["bcl"])
    with pytest.raises(ValueError, match="no pairs"):
        bench.run_bench([], ["magsac"])


def test_cli_random_weights_json_markdown_plot(tmp_path, capsys):
    out = tmp_path / "out"
    rc = bench.main(["--suite", "synthetic-tiny", "--limit", "4", "--methods", "magsac,bcl",
                     "--random-weights", "--no-progress", "--json", str(out / "r.json"),
                     "--markdown", str(out / "r.md"), "--plot", str(out / "r.png")])
    cap = capsys.readouterr()
    assert rc == 0
    assert "| BCLNet (RANDOM WEIGHTS) |" in cap.out and "| cv2 USAC_MAGSAC |" in cap.out
    assert "RANDOM weights" in cap.err
    res = json.loads((out / "r.json").read_text())
    assert set(res["results"]) == {"magsac", "bcl"}
    assert set(res["results"]["bcl"]) == set(BUCKETS)
    assert (out / "r.md").read_text() == cap.out
    assert (out / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_without_weights(capsys):
    assert bench.main(["--suite", "synthetic-tiny", "--limit", "4", "--methods", "magsac,bcl",
                       "--no-progress"]) == 2
    assert "need BCLNet weights" in capsys.readouterr().err
    assert bench.main(["--suite", "synthetic-tiny", "--limit", "4", "--weights",
                       "/nonexistent/w.pt", "--methods", "bcl", "--no-progress"]) == 2
    assert bench.main(["--suite", "synthetic-tiny", "--methods", "magsac,what"]) == 2
    # default methods: the BCLNet ones are skipped with a message, the rest runs
    assert bench.main(["--suite", "synthetic-tiny", "--limit", "4", "--no-progress"]) == 0
    cap = capsys.readouterr()
    assert "skipping ['bcl', 'bcl+magsac', 'default']" in cap.err
    assert "| cv2 USAC_MAGSAC |" in cap.out and "| BCLNet" not in cap.out


@pytest.mark.slow
def test_python_dash_m_runs_the_benchmark(tmp_path):
    env = {**os.environ, suites.CACHE_ENV_VAR: str(tmp_path / "c"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "bclfilter.bench.runner", "--suite",
                           "synthetic-tiny", "--limit", "4", "--methods", "magsac",
                           "--no-progress"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "### bucket all (4 pairs" in proc.stdout


def test_bench_cli_runs_the_images_suite(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("BCLFILTER_CACHE", str(tmp_path))
    out = tmp_path / "r.json"
    rc = bench.main(["--suite", "images:strecha-mini", "--gaps", "3", "--ratio", "0.8",
                     "--limit", "2", "--methods", "magsac", "--no-progress", "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["buckets"] == ["gap 3", "all"]
    assert res["bucket_stats"]["gap 3"]["num_pairs"] == 2
    assert res["suite_info"]["ratio"] == 0.8 and res["suite_info"]["gaps"] == [3]
    assert res["results"]["magsac"]["all"]["failures"] == 0
    capsys.readouterr()
    assert bench.main(["--suite", "synthetic-tiny", "--gaps", "2", "--methods", "magsac",
                       "--no-progress"]) == 2
    assert "apply to 'images:' suites only" in capsys.readouterr().err
