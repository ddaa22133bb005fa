import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from bclfilter import cli, weights

LEUVEN = cli.ASSETS


@pytest.fixture(autouse=True)
def _one_thread_no_weights(monkeypatch, tmp_path):
    torch.set_num_threads(1)
    # the tests must not depend on whether trained weights are installed (an install without
    # the shipped file; $BCLFILTER_WEIGHTS naming a missing file is an error now)
    monkeypatch.delenv("BCLFILTER_WEIGHTS", raising=False)
    monkeypatch.setattr(weights, "DEFAULT_WEIGHTS", tmp_path / "no-weights.pt")


def test_demo_without_weights_says_so_and_draws(capsys, tmp_path):
    out = tmp_path / "demo.png"
    assert cli.main(["demo", "--out", str(out), "--threads", "1", "--max-iters", "1000"]) == 0
    cap = capsys.readouterr()
    assert "NO TRAINED WEIGHTS" in cap.err
    assert "| bclfilter[FALLBACK, no weights] |" in cap.out
    assert "| cv2 USAC_MAGSAC |" in cap.out and "agreement:" in cap.out
    assert "fallback: no trained BCLNet weights" in cap.out
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_demo_random_weights_is_labelled(capsys):
    assert cli.main(["demo", "--random-weights", "--out", "", "--n-features", "400",
                     "--max-iters", "500", "--threads", "1"]) == 0
    cap = capsys.readouterr()
    assert "RANDOM WEIGHTS" in cap.err
    assert "| BCLNet[RANDOM WEIGHTS]+poselib |" in cap.out
    assert "picture:" not in cap.out


def test_match_with_K_file_writes_json(capsys, tmp_path):
    js, png = tmp_path / "m.json", tmp_path / "m.png"
    rc = cli.main(["match", str(LEUVEN / "leuvenA.jpg"), str(LEUVEN / "leuvenB.jpg"),
                   "--K", str(LEUVEN / "K.txt"), "--n-features", "500", "--json", str(js),
                   "--viz", str(png), "--max-iters", "1000", "--threads", "1"])
    assert rc == 0
    res = json.loads(js.read_text())
    assert res["intrinsics"]["source"] == "file"
    np.testing.assert_allclose(res["intrinsics"]["K1"], np.loadtxt(LEUVEN / "K.txt"))
    assert np.asarray(res["E"]).shape == (3, 3)
    assert res["num_inliers"] == len(res["inlier_matches"]) > 5
    assert res["fallback"].startswith("no trained BCLNet weights")
    assert np.asarray(res["R"]).shape == (3, 3) and len(res["t"]) == 3
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_match_npz_focal_and_stdout(capsys, tmp_path):
    img1 = cv2.imread(str(LEUVEN / "leuvenA.jpg"), cv2.IMREAD_GRAYSCALE)
    img2 = cv2.imread(str(LEUVEN / "leuvenB.jpg"), cv2.IMREAD_GRAYSCALE)
    orb = cv2.ORB_create(600)
    k1, d1 = orb.detectAndCompute(img1, None)
    k2, d2 = orb.detectAndCompute(img2, None)
    npz = tmp_path / "f.npz"
    np.savez(npz, keypoints1=np.array([k.pt for k in k1]), keypoints2=np.array([k.pt for k in k2]),
             descriptors1=d1, descriptors2=d2)
    rc = cli.main(["match", str(LEUVEN / "leuvenA.jpg"), str(LEUVEN / "leuvenB.jpg"), "--npz",
                   str(npz), "--focal", "650", "--refine", "ransac", "--max-iters", "1000",
                   "--threads", "1"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["intrinsics"]["source"] == "focal/pp flags" and res["features"].startswith("npz")
    assert res["num_matches"] == len(k1) and res["intrinsics"]["K1"][0][0] == 650
    assert res["intrinsics"]["K1"][0][2] == pytest.approx((img1.shape[1] - 1) / 2)


def test_match_image_size_approximation_is_announced(capsys):
    rc = cli.main(["match", str(LEUVEN / "leuvenA.jpg"), str(LEUVEN / "leuvenB.jpg"),
                   "--features", "orb", "--n-features", "300", "--max-iters", "500",
                   "--threads", "1"])
    cap = capsys.readouterr()
    assert rc == 0 and "APPROXIMATE intrinsics" in cap.err
    assert json.loads(cap.out)["intrinsics"]["source"] == "image-size approximation"


@pytest.mark.parametrize("extra,msg", [(["--K2", "x.txt"], "--K2 needs --K"),
                                       (["--pp", "1", "2"], "--pp needs --focal")])
def test_match_flag_errors(extra, msg, capsys):  # user errors: one line, exit status 2
    assert cli.main(["match", str(LEUVEN / "leuvenA.jpg"), str(LEUVEN / "leuvenB.jpg"),
                     *extra]) == 2
    assert msg in capsys.readouterr().err


def test_match_unreadable_image(tmp_path, capsys):
    (tmp_path / "none.jpg").write_bytes(b"not an image")
    assert cli.main(["match", str(tmp_path / "none.jpg"), str(LEUVEN / "leuvenB.jpg")]) == 2
    assert "could not read an image" in capsys.readouterr().err


def test_bench_is_wired_lazily(capsys, tmp_path):
    pytest.importorskip("bclfilter.bench")
    with pytest.raises(SystemExit) as exc:
        cli.main(["bench", "--help"])
    assert exc.value.code == 0 and "usage: bclfilter bench" in capsys.readouterr().out
    out = tmp_path / "b.json"
    rc = cli.main(["bench", "--suite", "synthetic-tiny", "--methods", "magsac", "--limit", "1",
                   "--no-progress", "--json", str(out)])
    assert rc == 0 and out.exists()


def test_bench_missing_module_is_reported(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "bclfilter.bench", None)
    # tiny arguments, in case the import is not blocked and the benchmark really runs
    assert cli.main(["bench", "--suite", "synthetic-tiny", "--limit", "1", "--methods",
                     "magsac"]) == 2
    assert "not part of this install" in capsys.readouterr().err


def test_console_entry_help():
    out = subprocess.run([sys.executable, "-m", "bclfilter.cli", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    for sub in ("demo", "match", "bench"):
        assert sub in out.stdout


def test_demo_without_matplotlib_reports_the_missing_picture(capsys, tmp_path, monkeypatch):
    import bclfilter.viz as viz

    def missing():
        raise ImportError("bclfilter.viz needs matplotlib")

    monkeypatch.setattr(viz, "_matplotlib", missing)
    out = tmp_path / "demo.png"
    assert cli.main(["demo", "--out", str(out), "--n-features", "400", "--max-iters", "500",
                     "--threads", "1"]) == 0
    assert "picture: not written (bclfilter.viz needs matplotlib)" in capsys.readouterr().out
    assert not out.exists()
