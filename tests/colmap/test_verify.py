"""bclfilter.colmap.verify_database: rows COLMAP reads back, resume, pair subsets, intrinsics,
missing extras, the CLI."""

from __future__ import annotations

import shutil
import sys

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from bclfilter.cli import main as cli_main  # noqa: E402
from bclfilter.colmap import ColmapVerificationWarning, MissingExtraError, read_pairs_file  # noqa: E402
from bclfilter.colmap import verify as verify_mod  # noqa: E402
from bclfilter.colmap import verify_database as _verify_database  # noqa: E402
from tests.colmap.helpers import build_database, raw_matches, read_rows  # noqa: E402


def verify_database(*args, **kwargs):
    # 1 torch thread: 2 threads on an oversubscribed 2-core machine made these tests 20x slower
    kwargs.setdefault("threads", 1)
    return _verify_database(*args, **kwargs)


CAL = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
UNCAL = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
DEGEN = pycolmap.TwoViewGeometryConfiguration.DEGENERATE


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return build_database(tmp_path_factory.mktemp("colmap_db"))[0]


@pytest.fixture
def db(template, tmp_path):
    path = tmp_path / "database.db"
    shutil.copy(template, path)
    return path


def _names(db_path):
    with pycolmap.Database.open(str(db_path)) as d:
        return {im.image_id: im.name for im in d.read_all_images()}


def test_threads_option_leaves_the_callers_setting(db):
    import torch

    torch.set_num_threads(2)
    verify_database(db, threads=1, progress=False)
    assert torch.get_num_threads() == 2


def test_round_trip_rows_are_what_colmap_reads(db, monkeypatch):
    written = {}
    real = verify_mod._two_view_geometry

    def spy(pc, r, m):
        written[int(r["pair_id"])] = (r, m)
        return real(pc, r, m)

    monkeypatch.setattr(verify_mod, "_two_view_geometry", spy)
    summary = verify_database(db, progress=False)
    raw = raw_matches(db)
    rows = read_rows(db)
    assert len(raw) == 6 and set(rows) == set(raw)  # every matched pair got a row
    assert summary["pairs"] == summary["verified"] == 6 and summary["duplicates_dropped"] == 0
    with pycolmap.Database.open(str(db)) as d:
        cam = d.read_all_cameras()[0]
    K = cam.calibration_matrix()
    for (i1, i2), g in rows.items():
        r, m = written[int(pycolmap.image_pair_to_pair_id(i1, i2))]
        np.testing.assert_array_equal(m, raw[(i1, i2)])
        np.testing.assert_array_equal(g.inlier_matches, m[r["inliers"]])
        assert int(g.config) == int(getattr(pycolmap.TwoViewGeometryConfiguration,
                                            r["config"]))
        if int(g.config) == int(DEGEN):
            continue
        assert int(g.config) == int(CAL)
        np.testing.assert_allclose(g.E, r["E"], atol=1e-12)
        np.testing.assert_allclose(g.F, r["F"], atol=1e-12)
        assert len(g.inlier_matches) >= 15
        # the inliers satisfy x2^T E x1 = 0 in COLMAP's own camera frame, and F = K^-T E K^-1
        with pycolmap.Database.open(str(db)) as d:
            k1, k2 = d.read_keypoints(i1)[:, :2], d.read_keypoints(i2)[:, :2]
        x1 = cam.cam_from_img(k1[g.inlier_matches[:, 0]].astype(np.float64))
        x2 = cam.cam_from_img(k2[g.inlier_matches[:, 1]].astype(np.float64))
        h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]
        algebraic = np.abs(np.einsum("ni,ij,nj->n", h2, g.E / np.linalg.norm(g.E), h1))
        assert np.median(algebraic) < 2e-3
        F = np.linalg.inv(K).T @ g.E @ np.linalg.inv(K)
        np.testing.assert_allclose(F / np.linalg.norm(F), g.F, atol=1e-9)
    assert sum(int(g.config) == int(CAL) for g in rows.values()) >= 5  # consecutive views


def test_pairs_subset_then_resume(db, tmp_path):
    names = _names(db)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"# two pairs\n{names[1]} {names[2]}\n\n{names[3]} {names[2]}\n")
    assert read_pairs_file(pairs) == [(names[1], names[2]), (names[3], names[2])]
    s1 = verify_database(db, pairs=pairs, progress=False)
    first = read_rows(db)
    assert s1["verified"] == 2 and set(first) == {(1, 2), (2, 3)}
    s2 = verify_database(db, resume=True, progress=False)
    assert s2["skipped"] == 2 and s2["verified"] == 4
    rows = read_rows(db)
    assert len(rows) == 6
    for key in first:  # skipped rows were left as they were
        np.testing.assert_array_equal(rows[key].inlier_matches, first[key].inlier_matches)
    s3 = verify_database(db, resume=True, progress=False)
    assert s3["skipped"] == 6 and s3["verified"] == 0
    # without resume every selected pair is verified again and its row replaced, not doubled
    s4 = verify_database(db, pairs=[(names[1], names[2])], progress=False)
    assert s4["verified"] == 1 and len(read_rows(db)) == 6


def test_pairs_errors(db, tmp_path):
    with pytest.raises(ValueError, match="not in the database"):
        verify_database(db, pairs=[("0000.jpg", "nope.jpg")], progress=False)
    bad = tmp_path / "bad.txt"
    bad.write_text("0000.jpg 0001.jpg extra\n")
    with pytest.raises(ValueError, match="NAME1 NAME2"):
        verify_database(db, pairs=bad, progress=False)
    with pytest.raises(ValueError, match="existing COLMAP database"):
        verify_database(tmp_path / "missing.db", progress=False)
    with pytest.raises(ValueError, match="min_inliers"):
        verify_database(db, min_inliers=2, progress=False)
    with pytest.raises(ValueError, match="uncalibrated"):
        verify_database(db, uncalibrated="guess", progress=False)
    assert read_rows(db) == {}  # nothing written by a refused call


def test_pairs_without_matches_are_refused(db):
    names = _names(db)
    with pycolmap.Database.open(str(db)) as d:
        d.delete_matches(1, 4)
    with pytest.raises(ValueError, match="no matches"):
        verify_database(db, pairs=[(names[1], names[4])], progress=False)


@pytest.mark.parametrize("mode", ["approx", "fundamental"])
def test_unknown_focal_is_uncalibrated_and_said(db, mode):
    with pycolmap.Database.open(str(db)) as d:
        cam = d.read_all_cameras()[0]
        cam.has_prior_focal_length = False
        d.update_camera(cam)
    with pytest.warns(ColmapVerificationWarning, match="without a prior focal length"):
        s = verify_database(db, uncalibrated=mode, progress=False)
    rows = read_rows(db)
    good = [g for g in rows.values() if int(g.config) != int(DEGEN)]
    assert s["uncalibrated"] == len(good) >= 5 and s["calibrated"] == 0
    for g in good:
        assert int(g.config) == int(UNCAL) and g.E is None and g.F.shape == (3, 3)


def test_min_inliers_makes_degenerate_rows(db):
    s = verify_database(db, min_inliers=100000, progress=False)
    rows = read_rows(db)
    assert s["degenerate"] == 6 and all(int(g.config) == int(DEGEN) for g in rows.values())
    assert all(len(g.inlier_matches) == 0 for g in rows.values())


def test_missing_extra_names_the_install_command(monkeypatch, db, capsys):
    real = sys.modules["pycolmap"]
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap -> ImportError
    with pytest.raises(MissingExtraError, match=r'pip install "bclfilter\[colmap\]"'):
        verify_database(db)
    assert cli_main(["colmap", "verify", "--database", str(db)]) == 2
    assert 'bclfilter[colmap]' in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)
    monkeypatch.setitem(sys.modules, "pycolmap", real)
    with pytest.raises(MissingExtraError, match=r'pip install "bclfilter\[ray\]"'):
        verify_database(db, workers=2, progress=False)


def test_cli_verify(db, capsys):
    assert cli_main(["colmap", "verify", "--database", str(db), "--no-progress",
                     "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert '"verified": 6' in out and len(read_rows(db)) == 6
    assert cli_main(["colmap", "verify", "--database", str(db), "--resume",
                     "--no-progress", "--threads", "1"]) == 0
    assert '"skipped": 6' in capsys.readouterr().out


def test_clean_shortcut_answers_cross_checked_pairs_and_can_be_turned_off(db, tmp_path):
    on = verify_database(db, progress=False)
    rows_on = {k: (int(g.config), len(g.inlier_matches)) for k, g in read_rows(db).items()}
    other = tmp_path / "off.db"
    shutil.copy(db, other)
    off = verify_database(other, progress=False, clean_inlier_ratio=None, resume=False)
    # COLMAP's ratio-tested, cross-checked matches of neighbouring views are clean
    assert on["clean_shortcut"] >= 1 and off["clean_shortcut"] == 0
    assert on["verified"] == off["verified"] == 6
    rows_off = {k: (int(g.config), len(g.inlier_matches)) for k, g in read_rows(other).items()}
    assert {k: c for k, (c, _) in rows_on.items()} == {k: c for k, (c, _) in rows_off.items()}
    with pytest.raises(ValueError, match="clean_inlier_ratio"):
        verify_database(db, progress=False, clean_inlier_ratio=1.5)


def test_cli_clean_inlier_ratio_flag(db, capsys):
    import json

    assert cli_main(["colmap", "verify", "--database", str(db), "--no-progress", "--threads",
                     "1", "--clean-inlier-ratio", "none"]) == 0
    assert json.loads(capsys.readouterr().out)["clean_shortcut"] == 0
    with pytest.raises(SystemExit):
        cli_main(["colmap", "verify", "--database", str(db), "--clean-inlier-ratio", "most"])
    assert "expected a number in (0, 1] or 'none'" in capsys.readouterr().err
