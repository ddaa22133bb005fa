"""Pooled Bougnoux focal lengths from a database's raw matches (bclfilter.colmap.intrinsics)."""

import json

import numpy as np
import pytest

from tests.colmap.helpers import STRECHA, build_database

pycolmap = pytest.importorskip("pycolmap")

from bclfilter.colmap.intrinsics import FocalConfig, estimate_focals  # noqa: E402

NAMES = ("0000.jpg", "0001.jpg", "0002.jpg", "0003.jpg", "0004.jpg")


def true_focal(scene="fountain-P11") -> float:
    cams = json.loads((STRECHA / scene / "cameras.json").read_text())["cameras"]
    return float(np.mean([c["K"][0][0] for c in cams.values()]))


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    db, _ = build_database(tmp_path_factory.mktemp("focal"), names=NAMES, calibrated=False)
    return db


def test_pooled_focal_is_near_the_true_one_without_intrinsics(database):
    with pycolmap.Database.open(str(database)) as db:
        guess = float(db.read_all_cameras()[0].params[0])
        est = estimate_focals(db, FocalConfig(min_estimates=8))
    (entry,) = est.values()
    f = true_focal()
    assert abs(guess / f - 1) > 0.2          # COLMAP's guess is far off: the test means something
    assert entry["trusted"], entry["reason"]
    assert entry["estimates"] >= 8
    assert abs(entry["focal"] / f - 1) < 0.05
    assert entry["spread"] < 0.1


def test_disagreeing_or_too_few_pairs_are_not_trusted(database):
    with pycolmap.Database.open(str(database)) as db:
        tight = estimate_focals(db, FocalConfig(min_estimates=8, max_spread=1e-6))
        few = estimate_focals(db, FocalConfig(min_estimates=1000))
    (t,), (f,) = tight.values(), few.values()
    assert not t["trusted"] and "disagree" in t["reason"]
    assert not f["trusted"] and "fewer than 1000" in f["reason"]
    assert t["focal"] == pytest.approx(f["focal"])      # the estimate is still reported


def test_focal_config_refuses_bad_values():
    with pytest.raises(ValueError, match="threshold"):
        FocalConfig(threshold=0)
    with pytest.raises(ValueError, match="min_estimates"):
        FocalConfig(min_estimates=0)
