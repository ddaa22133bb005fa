"""``bclfilter colmap reconstruct`` end to end on the shipped Strecha images."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from bclfilter.cli import main as cli_main  # noqa: E402
from bclfilter.colmap import reconstruct  # noqa: E402
from tests.colmap.helpers import STRECHA, pinhole_params, read_rows  # noqa: E402


def _gt_centres(scene: str) -> dict:
    cams = json.loads((STRECHA / scene / "cameras.json").read_text())["cameras"]
    return {n: -np.asarray(c["R"]).T @ np.asarray(c["t"]) for n, c in cams.items()}


def _centre_error(rec, scene: str) -> np.ndarray:
    gt = _gt_centres(scene)
    names = [im.name for im in rec.images.values() if im.has_pose]
    est = np.array([np.asarray(rec.find_image_with_name(n).projection_center()).reshape(3)
                    for n in names])
    tgt = np.array([gt[n] for n in names])
    sim = pycolmap.estimate_sim3d(est, tgt)
    return np.linalg.norm(sim * est - tgt, axis=1)


@pytest.mark.parametrize("verification", ["bclfilter", "colmap"])
def test_cli_reconstruct_small(tmp_path, capsys, verification):
    images = tmp_path / "images"
    images.mkdir()
    for n in ("0003.jpg", "0004.jpg", "0005.jpg"):
        shutil.copy(STRECHA / "fountain-P11" / n, images / n)
    out = tmp_path / "out"
    argv = ["colmap", "reconstruct", str(images), str(out), "--camera-model", "PINHOLE",
            "--camera-params", pinhole_params("fountain-P11"), "--single-camera",
            "--max-num-features", "1024", "--num-threads", "1", "--verification",
            verification, "--no-progress", "--threads", "1"]
    assert cli_main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["models"][0]["registered_images"] == 3
    rec = pycolmap.Reconstruction(out / "sparse" / "0")  # a normal COLMAP model on disk
    assert rec.num_reg_images() == 3 and rec.num_points3D() > 100
    assert rec.compute_mean_reprojection_error() < 1.0
    rows = read_rows(out / "database.db")
    assert len(rows) == 3
    if verification == "bclfilter":
        assert report["verify"]["calibrated"] == 3
    else:
        assert report["verify"] is None
    # a second run into the same folder is refused unless --overwrite
    assert cli_main(argv) == 2
    assert "exists already" in capsys.readouterr().err


def test_reconstruct_refuses_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="folder of images"):
        reconstruct(tmp_path / "none", tmp_path / "out")
    with pytest.raises(ValueError, match="matcher"):
        reconstruct(tmp_path, tmp_path / "out", matcher="vocab")
    with pytest.raises(ValueError, match="camera model"):
        reconstruct(tmp_path, tmp_path / "out", camera_model="FISH")


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["fountain-P11", "Herz-Jesus-P8"])
def test_reconstruct_shipped_scene_registers_every_image(tmp_path, scene):
    # the shipped folder as it is (its cameras.json is skipped by COLMAP as a non-image)
    res = reconstruct(STRECHA / scene, tmp_path / "out", camera_model="PINHOLE",
                      camera_params=pinhole_params(scene), single_camera=True,
                      num_threads=1, progress=False)
    rec = max(res["reconstructions"].values(), key=lambda r: r.num_reg_images())
    n_images = len(_gt_centres(scene))
    assert rec.num_reg_images() == n_images
    err = _centre_error(rec, scene)
    assert err.max() < 0.05  # metres; measured max 5.2 mm (fountain), 8.4 mm (Herz-Jesus)


def _four_images(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    for n in ("0003.jpg", "0004.jpg", "0005.jpg", "0006.jpg"):
        shutil.copy(STRECHA / "fountain-P11" / n, images / n)
    return images


def _gt_focal(scene: str) -> float:
    cams = json.loads((STRECHA / scene / "cameras.json").read_text())["cameras"]
    return float(np.asarray(next(iter(cams.values()))["K"])[0, 0])


def test_auto_without_intrinsics_self_calibrates_only_where_the_pairs_agree(tmp_path):
    from bclfilter.colmap.intrinsics import FocalConfig

    # no camera passes the agreement test: no first mapping, COLMAP's rows stand, and it says so
    res = reconstruct(_four_images(tmp_path), tmp_path / "out", single_camera=True,
                      max_num_features=1024, num_threads=1, threads=1, progress=False,
                      focal=FocalConfig(min_estimates=1000))
    assert res["verification"] == "two-pass" and res["verify"] is None
    assert "no prior focal length" in res["note"] and "no camera passed" in res["note"]
    assert "pass1_map" not in res["seconds"]
    (entry,) = res["intrinsics"].values()
    assert entry["source"] == "colmap" and "self-calibration refused" in entry["reason"]
    assert len(read_rows(tmp_path / "out" / "database.db")) == 6


@pytest.mark.slow
def test_two_pass_adopts_the_first_pass_focal(tmp_path):
    out = tmp_path / "out"
    from bclfilter.colmap.intrinsics import FocalConfig

    res = reconstruct(_four_images(tmp_path), out, single_camera=True, max_num_features=1024,
                      num_threads=1, threads=1, progress=False,
                      focal=FocalConfig(min_estimates=6))          # auto: two-pass here
    assert res["verification"] == "two-pass"
    (cid, entry), = res["intrinsics"].items()
    assert entry["source"] == "pass1" and entry["registered_images"] == 4
    # the principal point was estimated too (COLMAP's guess is the image centre, (320, 213.5)
    # for these 640 x 427 images) and stayed within the plausibility bound
    cx, cy = entry["params"][1:3]
    assert (cx, cy) != pytest.approx((320.0, 213.5), abs=1e-6)
    assert abs(cx - 320.0) < 0.1 * 640 and abs(cy - 213.5) < 0.1 * 427
    # COLMAP's guess is 1.2 * max(w, h); the first pass's bundle adjustment is near the truth
    assert abs(entry["params"][0] / _gt_focal("fountain-P11") - 1) < 0.05
    with pycolmap.Database.open(str(out / "database.db")) as db:
        cam = db.read_camera(cid)
    assert cam.has_prior_focal_length and cam.params[0] == pytest.approx(entry["params"][0])
    assert res["verify"]["calibrated"] == res["verify"]["verified"] == 6  # all pairs again
    assert json.loads((out / "intrinsics.json").read_text())[str(cid)] == entry
    assert (out / "pass1" / "0").is_dir() and "pass1_map" in res["seconds"]
    rec = max(res["reconstructions"].values(), key=lambda r: r.num_reg_images())
    assert rec.num_reg_images() == 4


@pytest.mark.slow
def test_two_pass_keeps_colmaps_verification_for_a_camera_it_cannot_trust(tmp_path):
    from bclfilter.colmap.intrinsics import FocalConfig
    from bclfilter.colmap.reconstruct import AutoConfig

    res = reconstruct(_four_images(tmp_path), tmp_path / "out", single_camera=True,
                      max_num_features=1024, num_threads=1, threads=1, progress=False,
                      verification="two-pass", auto=AutoConfig(min_images=5),
                      focal=FocalConfig(min_estimates=6))
    (cid, entry), = res["intrinsics"].items()
    assert entry["source"] == "colmap" and entry["guess"]
    assert "fewer than 5" in entry["reason"]
    assert res["verify"] is None  # no pair of trusted cameras: COLMAP's rows stay
    assert len(read_rows(tmp_path / "out" / "database.db")) == 6


def test_auto_with_intrinsics_is_one_bclfilter_pass(tmp_path):
    res = reconstruct(_four_images(tmp_path), tmp_path / "out", camera_model="PINHOLE",
                      camera_params=pinhole_params("fountain-P11"), single_camera=True,
                      max_num_features=1024, num_threads=1, threads=1, progress=False)
    assert res["verification"] == "bclfilter" and res["intrinsics"] is None
    assert "every camera has a prior focal length" in res["note"]
    assert res["verify"]["calibrated"] == 6 and "pass1_map" not in res["seconds"]


@pytest.mark.slow
@pytest.mark.parametrize("keep", [True, False])
def test_two_pass_keeps_colmaps_row_where_bclfilter_rejects_a_pair(tmp_path, monkeypatch,
                                                                   keep):
    import importlib

    rc = importlib.import_module("bclfilter.colmap.reconstruct")  # the module, not the function

    def reject_all(db_path, pairs=None, **_):
        """A verification that finds every pair DEGENERATE."""
        with pycolmap.Database.open(str(db_path)) as db:
            for pid in list(db.read_two_view_geometries()[0]):
                g = pycolmap.TwoViewGeometry()
                g.config = pycolmap.TwoViewGeometryConfiguration.DEGENERATE
                db.update_two_view_geometry(*pycolmap.pair_id_to_image_pair(int(pid)), g)
        return {"verified": len(pairs), "degenerate": len(pairs)}

    monkeypatch.setattr(rc, "verify_database", reject_all)
    res = rc.reconstruct(_four_images(tmp_path), tmp_path / "out", single_camera=True,
                         max_num_features=1024, num_threads=1, threads=1, progress=False,
                         verification="two-pass", auto=rc.AutoConfig(keep_colmap_pairs=keep),
                         focal=rc.FocalConfig(min_estimates=6))
    with pycolmap.Database.open(str(tmp_path / "out" / "database.db")) as db:
        configs = [db.read_two_view_geometry(i, j).config
                   for i in range(1, 5) for j in range(i + 1, 5)]
    degenerate = configs.count(pycolmap.TwoViewGeometryConfiguration.DEGENERATE)
    if keep:  # COLMAP accepted all 6 pairs in the first pass: all its rows come back
        assert res["verify"]["kept_colmap"] == 6 and degenerate == 0
        assert max(r.num_reg_images() for r in res["reconstructions"].values()) == 4
    else:
        assert "kept_colmap" not in res["verify"] and degenerate == 6
        assert not res["reconstructions"]


def test_bougnoux_writes_the_pooled_focal_as_prior_and_verifies_again(tmp_path):
    from bclfilter.colmap.intrinsics import FocalConfig

    out = tmp_path / "out"
    res = reconstruct(_four_images(tmp_path), out, single_camera=True, max_num_features=1024,
                      num_threads=1, threads=1, progress=False, verification="bougnoux",
                      focal=FocalConfig(min_estimates=6))
    assert res["verification"] == "bougnoux" and "pass1_map" not in res["seconds"]
    (cid, entry), = res["intrinsics"].items()
    assert entry["source"] == "bougnoux", entry["reason"]
    assert abs(entry["focal"] / _gt_focal("fountain-P11") - 1) < 0.05   # the guess is +34 %
    with pycolmap.Database.open(str(out / "database.db")) as db:
        cam = db.read_camera(cid)
    assert cam.has_prior_focal_length and cam.params[0] == pytest.approx(entry["focal"])
    assert res["verify"]["calibrated"] == res["verify"]["verified"] == 6
    assert json.loads((out / "intrinsics.json").read_text())[str(cid)] == entry


def test_bougnoux_keeps_colmaps_rows_for_a_camera_it_cannot_trust(tmp_path):
    from bclfilter.colmap.intrinsics import FocalConfig

    res = reconstruct(_four_images(tmp_path), tmp_path / "out", single_camera=True,
                      max_num_features=1024, num_threads=1, threads=1, progress=False,
                      verification="bougnoux", focal=FocalConfig(min_estimates=100))
    (cid, entry), = res["intrinsics"].items()
    assert entry["source"] == "colmap" and "fewer than 100" in entry["reason"]
    assert res["verify"] is None
    assert len(read_rows(tmp_path / "out" / "database.db")) == 6
