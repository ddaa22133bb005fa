"""The real-photo builder's pure parts: the manifest, point filtering and pair selection on
known geometry, and the COLMAP-to-OpenCV camera conversion."""

import json

import numpy as np
import pytest

from weights_tools import real_data as rd


def test_the_manifest_loads_and_every_source_has_provenance():
    sources = rd.load_sources()
    assert sources and all(s.repo.count("/") == 1 and s.license and s.path for s in
                           sources.values())
    assert {"train", "val"} <= {s.split for s in sources.values()}


def test_a_bad_manifest_entry_is_refused(tmp_path):
    good = {"id": "a", "repo": "o/r", "commit": "abcdef1", "path": "img", "license": "CC0",
            "split": "train", "kind": "object"}
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"sources": [{**good, "split": "test"}]}))
    with pytest.raises(ValueError, match="split"):
        rd.load_sources(path)
    path.write_text(json.dumps({"sources": [{**good, "commit": "HEAD"}]}))
    with pytest.raises(ValueError, match="commit"):
        rd.load_sources(path)
    path.write_text(json.dumps({"sources": [{**good, "colour": "red"}]}))
    with pytest.raises(TypeError):
        rd.load_sources(path)
    path.write_text(json.dumps({"sources": [good, good]}))
    with pytest.raises(ValueError, match="duplicate"):
        rd.load_sources(path)


def _rig():
    """Three cameras 1 m apart on the x axis looking down +z, points 10 m away."""
    centres = {1: np.array([0.0, 0, 0]), 2: np.array([1.0, 0, 0]), 3: np.array([2.0, 0, 0])}
    return centres


def test_points_need_a_long_track_a_small_error_and_a_wide_angle():
    c = _rig()
    far = np.array([1.0, 0, 10.0])
    points = {
        10: (far, [1, 2, 3], 0.5),          # kept: 3 views, 11.4 deg between views 1 and 3
        11: (far, [1, 2], 0.5),             # track too short
        12: (far, [1, 2, 3], 1.5),          # reprojection error too large
        13: (np.array([1.0, 0, 1e4]), [1, 2, 3], 0.5),   # 0.01 deg: no triangulation angle
        14: (far, [1, 1, 2, 3], 0.2),       # a repeated image id counts once
    }
    kept = rd.filter_points(points, c)
    assert kept == {10: [1, 2, 3], 14: [1, 2, 3]}
    assert rd.filter_points(points, c, rd.FilterConfig(min_track=2))[11] == [1, 2]


def test_pairs_are_scored_by_shared_points_over_the_smaller_image():
    c = _rig()
    rng = np.random.default_rng(0)
    xyz = {p: np.r_[rng.uniform(-3, 3, 2), 10.0] for p in range(200)}
    tracks = {p: [1, 2] for p in range(100)}               # 100 points seen by 1 and 2
    tracks.update({p: [1, 2, 3] for p in range(100, 140)})  # 40 by all three
    tracks.update({p: [3] for p in range(140, 200)})        # 60 by 3 alone
    pairs = rd.covisible_pairs(tracks, xyz, c, rd.PairConfig(min_shared=30, min_overlap=0.1))
    by = {tuple(p["images"]): p for p in pairs}
    assert set(by) == {(1, 2), (1, 3), (2, 3)}
    assert by[(1, 2)]["shared"] == 140 and by[(1, 2)]["overlap"] == 1.0
    assert by[(1, 3)]["shared"] == 40 and by[(1, 3)]["overlap"] == pytest.approx(40 / 100)
    # 1 m and 2 m baselines at 10 m: the wider pair has about twice the angle
    assert by[(1, 3)]["angle_deg"] == pytest.approx(2 * by[(1, 2)]["angle_deg"], rel=0.1)
    assert [p["overlap"] for p in pairs] == sorted((p["overlap"] for p in pairs), reverse=True)
    strict = rd.covisible_pairs(tracks, xyz, c, rd.PairConfig(min_overlap=0.5))
    assert [tuple(p["images"]) for p in strict] == [(1, 2)]
    assert len(rd.covisible_pairs(tracks, xyz, c, rd.PairConfig(max_pairs=2))) == 2
    wide = rd.covisible_pairs(tracks, xyz, c, rd.PairConfig(min_angle_deg=8.0))
    assert [tuple(p["images"]) for p in wide] == [(1, 3)]


class _Camera:
    model_name, width, height, params = "PINHOLE", 640, 480, [500.0, 510.0, 320.5, 240.5]


class _Image:
    def __init__(self, name, R, t):
        self.name, self.camera_id = name, 1
        self._R, self._t = R, t

    def cam_from_world(self):
        class Rot:
            def __init__(s, R):
                s.R = R

            def matrix(s):
                return s.R

        class Rigid:
            rotation, translation = Rot(self._R), self._t
        return Rigid()


class _Rec:
    def __init__(self, images, model="PINHOLE"):
        self.images, self.cam = images, _Camera()
        self.cam.model_name = model

    def reg_image_ids(self):
        return list(self.images)

    def image(self, i):
        return self.images[i]

    def camera(self, i):
        return self.cam


def test_pinhole_cameras_move_the_principal_point_to_opencvs_convention():
    R = np.eye(3)
    cams = rd.pinhole_cameras(_Rec({1: _Image("a.jpg", R, np.array([1.0, 2, 3]))}))
    K = np.array(cams["a.jpg"]["K"])
    assert np.allclose(K, [[500, 0, 320], [0, 510, 240], [0, 0, 1]])
    assert cams["a.jpg"]["t"] == [1.0, 2.0, 3.0] and cams["a.jpg"]["width"] == 640
    with pytest.raises(ValueError, match="PINHOLE"):
        rd.pinhole_cameras(_Rec({1: _Image("a.jpg", R, np.zeros(3))}, model="SIMPLE_RADIAL"))


def _mini_scene(tmp_path, names=("0000.jpg", "0001.jpg", "0002.jpg")):
    """Shipped Strecha images as a built scene (cameras.json, pairs.json of neighbours)."""
    from bclfilter.bench.images import strecha_mini_dir

    src = strecha_mini_dir() / "fountain-P11"
    scene = tmp_path / "s"
    scene.mkdir()
    cams = json.loads((src / "cameras.json").read_text())["cameras"]
    keep = {k: v for k, v in cams.items() if k in names}
    for name in keep:
        (scene / name).write_bytes((src / name).read_bytes())
    (scene / "cameras.json").write_text(json.dumps({"cameras": keep}))
    (scene / "pairs.json").write_text(json.dumps(
        {"pairs": [{"images": [a, b]} for a, b in zip(names, names[1:])]}))
    return scene, keep


def test_export_writes_every_style_with_the_suites_labels(tmp_path):
    from bclfilter.bench.hdf5 import read_pairs

    scene, keep = _mini_scene(tmp_path)
    out = tmp_path / "train.hdf5"
    counts = rd.export_pairs([scene], out, styles=("nn", "ratio"), n_features=500,
                             cache_directory=tmp_path / "cache")
    assert counts == {"s/nn": 2, "s/ratio": 2}
    recs = read_pairs(out)
    assert len(recs) == 4
    nn, ratio = recs[0], recs[2]
    assert ratio.num_points < nn.num_points                    # the ratio test removes matches
    assert np.all(ratio.ratios <= 0.8) and nn.ratios.max() > 0.8
    assert np.allclose(nn.f1, [keep["0000.jpg"]["K"][0][0], keep["0000.jpg"]["K"][1][1]])
    assert 0.05 < np.mean(nn.ys < 1e-4) < 0.95                  # labels under the true pose
    with pytest.raises(ValueError, match="style"):
        rd.export_pairs([scene], out, styles=("lightglue",))


def test_export_learned_styles_disk_mutual_and_lightglue(tmp_path):
    from bclfilter.bench.hdf5 import read_pairs
    from tests.helpers import skip_without_learned

    skip_without_learned("disk", lightglue=True)
    scene, _ = _mini_scene(tmp_path, names=("0000.jpg", "0001.jpg"))
    out = tmp_path / "learned.hdf5"
    counts = rd.export_pairs([scene], out, styles=("disk-mutual", "disk-lightglue"),
                             cache_directory=tmp_path / "cache")
    assert counts == {"s/disk-mutual": 1, "s/disk-lightglue": 1}
    mutual, glue = read_pairs(out)
    assert 50 < mutual.num_points <= 2048 and 50 < glue.num_points <= 2048
    # LightGlue's matches of a neighbouring view are cleaner than mutual nearest neighbours
    assert np.mean(glue.ys < 1e-4) > np.mean(mutual.ys < 1e-4) > 0.2
