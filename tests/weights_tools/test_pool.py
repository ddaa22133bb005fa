"""The rendered-pair pool (weights_tools.data.pool) and the v2 rendered variants it uses."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from bclfilter.bench.synthetic import pair_rng, rotation_angle_deg
from weights_tools.data.pool import PoolReader, fill_pool, render_pool_pair
from weights_tools.data.rendered import RenderConfig, render_pair

THR = 1e-4


@pytest.fixture(scope="module", autouse=True)
def _one_cv_thread():
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield
    cv2.setNumThreads(threads)


@pytest.fixture(scope="module")
def tiny_pool(tmp_path_factory):
    d = tmp_path_factory.mktemp("pool")
    res = fill_pool(d, 3, seed=5, variant="tiny", shard_size=2, workers=1)
    return d, res


def test_pool_round_trip_and_cost_record(tiny_pool):
    d, res = tiny_pool
    assert res["shards"] == 2 and res["seconds_per_pair"] > 0
    man = json.loads((d / "manifest.json").read_text())
    assert man["fills"][0]["seconds_per_pair"] == pytest.approx(res["seconds_per_pair"])
    reader = PoolReader(d)
    assert reader.size == 0  # nothing is used before refresh
    assert reader.refresh() == 4  # whole shards: 3 pairs asked, 2 shards of 2 written
    for k in range(4):
        want = render_pool_pair(5, k, "tiny")
        got = reader.get(k)
        np.testing.assert_array_equal(got["xs"], want["xs"].astype(np.float32))
        np.testing.assert_array_equal(got["ys"], want["ys"].astype(np.float32))
        np.testing.assert_array_equal(got["mutuals"], want["mutuals"])
        np.testing.assert_array_equal(got["R"], want["R"])
        np.testing.assert_array_equal(got["K2"], want["K2"])
        assert got["scene"] == want["scene"]
    with pytest.raises(IndexError):
        reader.get(4)


def test_pool_refuses_another_spec_and_a_size_it_does_not_hold(tiny_pool):
    d, _ = tiny_pool
    with pytest.raises(ValueError, match="was made with"):
        fill_pool(d, 2, seed=6, variant="tiny", shard_size=2)
    reader = PoolReader(d)
    assert reader.refresh(2) == 2  # a checkpoint's smaller size is honoured
    with pytest.raises(ValueError, match="holds 4"):
        reader.refresh(6)
    assert fill_pool(d, 4, seed=5, variant="tiny", shard_size=2)["shards"] == 0  # complete


def test_not_a_pool(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest"):
        PoolReader(tmp_path)


def test_rendered_object_scene_orbits_an_object_on_an_empty_background():
    cfg = RenderConfig(image_size=(320, 240), n_features=500, scene_mix=(0, 0, 0, 1))
    p = render_pair(pair_rng(7, 1), cfg, return_images=True)
    assert p.scene == "object"
    img1, _ = p.images
    # empty background: the image border (outside the framed object) is dark and flat
    border = np.concatenate([img1[:8].ravel(), img1[-8:].ravel()])
    assert np.median(border) < 40
    # labels exact as for the other scenes: matches at the true projection are inliers
    err = np.linalg.norm(p.kp2 - p.kp2_true, axis=1)
    close = p.gt_visible & (err < 1.0)
    assert close.sum() >= 10 and np.all(p.ys[close] < THR)
    assert rotation_angle_deg(p.R) > 1.0


def test_rendered_v2_cameras_narrow_fov_and_large_roll():
    cfg = RenderConfig(image_size=(320, 240), n_features=300, fov_deg_range=(12.0, 20.0),
                       fov_sampling="log_focal", roll_deg=180.0, principal_offset_frac=0.12)
    p = render_pair(pair_rng(9, 0), cfg)
    fov = math.degrees(2 * math.atan(160.0 / p.K1[0, 0]))
    assert 12.0 <= fov <= 20.0
    err = np.linalg.norm(p.kp2 - p.kp2_true, axis=1)
    close = p.gt_visible & (err < 1.0)
    assert np.all(p.ys[close] < THR)
    with pytest.raises(ValueError, match="fov_sampling"):
        RenderConfig(fov_sampling="normal")
    with pytest.raises(ValueError, match="scene_mix"):
        RenderConfig(scene_mix=(1, 1))


@pytest.mark.slow
def test_two_workers_write_the_same_shards(tmp_path, tiny_pool):
    d, _ = tiny_pool
    fill_pool(tmp_path, 4, seed=5, variant="tiny", shard_size=2, workers=2)
    a, b = PoolReader(d), PoolReader(tmp_path)
    a.refresh(), b.refresh()
    for k in range(4):
        np.testing.assert_array_equal(a.get(k)["xs"], b.get(k)["xs"])


def test_pool_key_ignores_docstrings_and_comments_only():
    from weights_tools.data.pool import _code_digest

    a = 'def f(x):\n    """Doc."""\n    return x + 1\n'
    b = 'def f(x):\n    # a comment\n    """Another doc,\n    longer."""\n    return x + 1\n'
    c = 'def f(x):\n    """Doc."""\n    return x + 2\n'
    assert _code_digest(a) == _code_digest(b)
    assert _code_digest(a) != _code_digest(c)
