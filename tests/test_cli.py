"""The command line (bclfilter.cli): demo, match (K files, npz matcher outputs, focal flags),
the bench wiring, --help and --version, and user errors as one line with exit status 2."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

import bclfilter
from bclfilter import cli, weights
from tests.helpers import skip_without_learned

LEUVEN = cli.ASSETS
A, B = str(LEUVEN / "leuvenA.jpg"), str(LEUVEN / "leuvenB.jpg")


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


def test_match_mutual_sift_is_a_subset_and_recorded(capsys):
    base = ["match", A, B, "--K", str(LEUVEN / "K.txt"), "--n-features", "500",
            "--max-iters", "500", "--threads", "1"]
    assert cli.main(base) == 0
    nn = json.loads(capsys.readouterr().out)
    assert cli.main([*base, "--matcher", "mutual"]) == 0
    mutual = json.loads(capsys.readouterr().out)
    assert nn["features"] == "sift (500)" and mutual["features"] == "sift (500) + mutual"
    assert 5 < mutual["num_matches"] < nn["num_matches"] == nn["num_keypoints"][0]
    assert mutual["num_keypoints"] == nn["num_keypoints"]


def test_match_lightglue_with_sift_is_a_user_error(capsys, monkeypatch):
    monkeypatch.setattr(cli, "_feature_matches", lambda *a: pytest.fail("matched before checks"))
    assert cli.main(["match", A, B, "--matcher", "lightglue"]) == 2
    err = capsys.readouterr().err
    assert "disk+lightglue" in err and "'sift'" in err


def test_feature_and_matcher_choices_are_the_library_s():
    from bclfilter.features import EXTRACTORS, MATCHERS

    assert tuple(cli._FEATURE_NAMES) == EXTRACTORS and tuple(cli._MATCHER_NAMES) == MATCHERS


@pytest.mark.slow
def test_match_disk_lightglue_on_leuven(capsys):
    """DISK + LightGlue on the leuven pair (about 14 s on one busy core)."""
    skip_without_learned("disk", lightglue=True)
    assert cli.main(["match", A, B, "--features", "disk", "--matcher", "lightglue", "--K",
                     str(LEUVEN / "K.txt"), "--max-iters", "1000", "--threads", "1"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["features"] == "disk (2000) + lightglue"
    assert max(res["num_keypoints"]) <= 2000 and 100 < res["num_matches"] < 2000
    assert res["num_inliers"] > 50 and np.asarray(res["R"]).shape == (3, 3)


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
    pytest.importorskip("bclfilter.bench.runner")
    with pytest.raises(SystemExit) as exc:
        cli.main(["bench", "--help"])
    assert exc.value.code == 0 and "usage: bclfilter bench" in capsys.readouterr().out
    out = tmp_path / "b.json"
    rc = cli.main(["bench", "--suite", "synthetic-tiny", "--methods", "magsac", "--limit", "1",
                   "--no-progress", "--json", str(out)])
    assert rc == 0 and out.exists()


def test_bench_missing_module_is_reported(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "bclfilter.bench.runner", None)
    # tiny arguments, in case the import is not blocked and the benchmark really runs
    assert cli.main(["bench", "--suite", "synthetic-tiny", "--limit", "1", "--methods",
                     "magsac"]) == 2
    assert "not part of this install" in capsys.readouterr().err


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for sub in ("demo", "match", "bench", "export", "colmap"):
        assert sub in out


@pytest.mark.slow
@pytest.mark.parametrize("module", ["bclfilter", "bclfilter.cli"])
def test_python_dash_m_runs_the_cli(module):
    """``python -m bclfilter`` and ``python -m bclfilter.cli`` (a subprocess: about 2.5 s of
    imports each)."""
    out = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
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


def test_version_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"bclfilter {bclfilter.__version__}"


def _bad_arguments(tmp):
    sing, nan_k = tmp / "sing.txt", tmp / "nan.txt"
    np.savetxt(sing, np.zeros((3, 3)))
    np.savetxt(nan_k, np.full((3, 3), np.nan))
    corrupt_w = tmp / "w.pt"
    corrupt_w.write_bytes(b"junk")
    kp = np.random.default_rng(0).uniform(0, 500, (50, 2))
    np.savez(tmp / "range.npz", keypoints1=kp, keypoints2=kp,
             matches=np.c_[np.arange(50), np.arange(50) + 10])
    np.savez(tmp / "float.npz", keypoints1=kp, keypoints2=kp,
             matches=np.c_[np.arange(50), np.arange(50)].astype(float))
    (tmp / "bad.npz").write_bytes(b"PK\x03\x04junk")
    (tmp / "outdir").mkdir(exist_ok=True)
    return {
        "singular K": ["--K", str(sing)], "NaN K": ["--K", str(nan_k)],
        "corrupt weights": ["--weights", str(corrupt_w)],
        "missing weights": ["--weights", str(tmp / "none.pt")],
        "threshold -1": ["--threshold", "-1"], "threshold 0": ["--threshold", "0"],
        "threshold nan": ["--threshold", "nan"], "max-iters 0": ["--max-iters", "0"],
        "fov 200": ["--fov", "200"], "npz out of range": ["--npz", str(tmp / "range.npz")],
        "npz float matches": ["--npz", str(tmp / "float.npz")],
        "npz missing": ["--npz", str(tmp / "none.npz")],
        "npz corrupt": ["--npz", str(tmp / "bad.npz")],
        "json into a directory": ["--json", str(tmp / "outdir")],
        "viz into a missing directory": ["--viz", str(tmp / "no" / "such" / "v.png")],
        "threads -1": ["--threads", "-1"], "device bogus": ["--device", "bogus"],
        "focal 0": ["--focal", "0"], "focal -800": ["--focal", "-800"],
    }


BAD_ARGUMENTS = ["singular K", "NaN K", "corrupt weights", "missing weights", "threshold -1",
                 "threshold 0", "threshold nan", "max-iters 0", "fov 200", "npz out of range",
                 "npz float matches", "npz missing", "npz corrupt", "json into a directory",
                 "viz into a missing directory", "threads -1", "device bogus", "focal 0",
                 "focal -800"]


@pytest.mark.parametrize("name", BAD_ARGUMENTS)
def test_user_errors_are_one_line_and_exit_status_2(tmp_path, capsys, monkeypatch, name):
    """Each bad argument is reported before any matching starts (an npz brings its matches:
    nothing to skip there), as one line naming the program, without a traceback."""
    cases = _bad_arguments(tmp_path)
    assert sorted(cases) == sorted(BAD_ARGUMENTS)
    extra = cases[name]
    if "npz" not in name:
        monkeypatch.setattr(cli, "_feature_matches",
                            lambda *a: pytest.fail("matched before checks"))
    rc = cli.main(["match", A, B, *extra] if "max-iters" in name else
                  ["match", A, B, "--n-features", "200", "--max-iters", "200", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err and err[-1].startswith("bclfilter"), err
    assert "Traceback" not in "\n".join(err)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "bclfilter.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.mark.slow
def test_npz_with_lightglue_names_dist_in_k_file_and_float_indices(tmp_path):
    """python -m bclfilter.cli match --npz: LightGlue / hloc key names, distortion in the K
    file and from --dist, float match indices refused (four subprocesses, about 20 s)."""
    img1, img2 = LEUVEN / "leuvenA.jpg", LEUVEN / "leuvenB.jpg"
    g1, g2 = cv2.imread(str(img1), 0), cv2.imread(str(img2), 0)
    sift = cv2.SIFT_create(600)
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    m = cv2.BFMatcher().match(d1, d2)
    m0 = -np.ones(len(k1), np.int16)
    for x in m:
        m0[x.queryIdx] = x.trainIdx
    kp1 = np.array([k.pt for k in k1], np.float32)
    kp2 = np.array([k.pt for k in k2], np.float32)
    np.savez(tmp_path / "lg.npz", keypoints0=kp1[None], keypoints1=kp2[None], matches0=m0[None])
    pairs = np.array([[x.queryIdx, x.trainIdx] for x in m])
    np.savez(tmp_path / "float.npz", keypoints1=kp1, keypoints2=kp2,
             matches=pairs.astype(np.float32))
    K = np.loadtxt(LEUVEN / "K.txt")
    np.savetxt(tmp_path / "Kd.txt", np.r_[K.ravel(), [0.02, 0.0, 0.0, 0.0]][None])
    out = _cli("match", str(img1), str(img2), "--npz", "lg.npz", "--features", "orb", "--K",
               "Kd.txt", "--json", "o.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "--features orb is ignored" in out.stderr
    res = json.loads((tmp_path / "o.json").read_text())
    assert res["num_matches"] == int((m0 >= 0).sum())
    assert res["intrinsics"]["dist1"] == [0.02, 0.0, 0.0, 0.0]
    assert res["intrinsics"]["dist2"] == [0.02, 0.0, 0.0, 0.0]
    out = _cli("match", str(img1), str(img2), "--npz", "lg.npz", "--K", "Kd.txt", "--K2",
               str(LEUVEN / "K.txt"), "--dist", "0.01", "0", "0", "0", "--json", "o2.json",
               cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "--dist given: the distortion in the K file is ignored" in out.stderr
    res = json.loads((tmp_path / "o2.json").read_text())
    assert res["intrinsics"]["dist1"] == [0.01, 0.0, 0.0, 0.0]
    assert res["intrinsics"]["dist2"] is None  # --K2 names camera 2, which has none
    out = _cli("match", str(img1), str(img2), "--npz", "float.npz", "--K", str(LEUVEN / "K.txt"),
               cwd=tmp_path)
    assert out.returncode != 0 and "must hold integer index pairs" in out.stderr
    out = _cli("match", str(img1), str(img2), "--npz", "lg.npz", "--K", str(LEUVEN / "K.txt"),
               "--dist", "0.1", "0.2", cwd=tmp_path)
    assert out.returncode != 0 and "4, 5, 8, 12 or 14" in out.stderr
