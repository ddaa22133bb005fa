"""bclfilter.bench.images: the shipped Strecha mini set and the ``images:`` suite loader."""

import json

import cv2
import numpy as np
import pytest

from bclfilter.bench import images as realdata
from bclfilter.bench.images import rescale_intrinsics, strecha_mini_dir
from bclfilter.bench.suites import load_suite

SCENES = ("fountain-P11", "Herz-Jesus-P8", "entry-P10")


def _cams(scene):
    return json.loads((strecha_mini_dir() / scene / "cameras.json").read_text())["cameras"]


# ----------------------------------------------------------------------------- shipped assets


@pytest.mark.parametrize("scene", SCENES)
def test_shipped_scene_images_match_cameras(scene):
    cams = _cams(scene)
    assert len(cams) >= 8
    for name, cam in cams.items():
        img = cv2.imread(str(strecha_mini_dir() / scene / name), cv2.IMREAD_GRAYSCALE)
        assert img.shape == (cam["height"], cam["width"]) == (427, 640)
        R = np.asarray(cam["R"])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)


def test_rescale_intrinsics_pixel_centre_convention():
    # A bright square covering old pixels [100, 140) x [60, 100) has its centroid at 119.5,
    # 79.5 (pixel centres at integers); after an INTER_AREA resize the centroid must land
    # where the rescaled K says: u' = s (u + 0.5) - 0.5.
    img = np.zeros((683, 1024), np.float32)
    img[60:100, 100:140] = 1.0
    small = cv2.resize(img, (640, 427), interpolation=cv2.INTER_AREA)
    ys, xs = np.mgrid[0:427, 0:640]
    cu, cv_ = (small * xs).sum() / small.sum(), (small * ys).sum() / small.sum()
    K = rescale_intrinsics(np.array([[1.0, 0, 119.5], [0, 1.0, 79.5], [0, 0, 1]]),
                           640 / 1024, 427 / 683)
    assert abs(K[0, 2] - cu) < 0.02 and abs(K[1, 2] - cv_) < 0.02
    assert K[0, 0] == pytest.approx(0.625) and K[1, 1] == pytest.approx(427 / 683)


def test_rescale_intrinsics_rejects_bad_shape():
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        rescale_intrinsics(np.eye(2), 0.5, 0.5)


def _sampson_px(F, p1, p2):
    x1 = np.c_[p1, np.ones(len(p1))]
    x2 = np.c_[p2, np.ones(len(p2))]
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    num = np.sum(x2 * Fx1, axis=1) ** 2
    return np.sqrt(num / (Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2))


def _gt_fundamental(cam1, cam2):
    R1, R2 = np.asarray(cam1["R"]), np.asarray(cam2["R"])
    t1, t2 = np.asarray(cam1["t"]), np.asarray(cam2["t"])
    R = R2 @ R1.T
    t = t2 - R @ t1
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    K1, K2 = np.asarray(cam1["K"]), np.asarray(cam2["K"])
    return np.linalg.inv(K2).T @ (tx @ R) @ np.linalg.inv(K1)


def test_shipped_cameras_explain_sift_matches():
    # Ratio-tested SIFT matches on a shipped pair: most lie on the ground-truth epipolar lines
    # within a pixel; a K whose principal point is off by 6 px explains them clearly worse.
    scene, a, b = "fountain-P11", "0003.jpg", "0004.jpg"
    cams = _cams(scene)
    sift = cv2.SIFT_create(1000)
    kps, descs = [], []
    for name in (a, b):
        img = cv2.imread(str(strecha_mini_dir() / scene / name), cv2.IMREAD_GRAYSCALE)
        kp, d = sift.detectAndCompute(img, None)
        kps.append(np.float64([k.pt for k in kp]))
        descs.append(d)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(descs[0], descs[1], k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.7 * m[1].distance]
    p1 = kps[0][[m.queryIdx for m in good]]
    p2 = kps[1][[m.trainIdx for m in good]]
    assert len(good) > 150
    d = _sampson_px(_gt_fundamental(cams[a], cams[b]), p1, p2)
    assert np.median(d) < 0.2  # measured 0.064 px
    assert np.mean(d < 1.0) > 0.8
    shifted = {k: dict(v) for k, v in cams.items()}
    for k in (a, b):
        K = np.array(shifted[k]["K"])
        K[1, 2] += 6.0
        shifted[k]["K"] = K.tolist()
    d_bad = _sampson_px(_gt_fundamental(shifted[a], shifted[b]), p1, p2)
    assert np.median(d_bad) > 2 * np.median(d)


@pytest.mark.parametrize("scene", SCENES)
def test_shipped_cameras_are_the_shared_ones_rescaled(scene, shared_data):
    src = shared_data / "strecha" / scene / "cameras.json"
    if not src.is_file():
        pytest.skip(f"{src} not found")
    big = json.loads(src.read_text())["cameras"]
    small = _cams(scene)
    assert sorted(big) == sorted(small)
    for name, cam in small.items():
        ref = big[name]
        K = rescale_intrinsics(ref["K"], cam["width"] / ref["width"],
                               cam["height"] / ref["height"])
        np.testing.assert_allclose(cam["K"], K, rtol=0, atol=1e-9)
        assert cam["R"] == ref["R"] and cam["t"] == ref["t"]


# ----------------------------------------------------------------------------- images: suite


@pytest.fixture(scope="module")
def feature_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("features")


@pytest.fixture(scope="module")
def mini(feature_cache):
    """Two gap-2 pairs and one gap-3 pair of the shipped fountain scene, plain NN."""
    d = realdata.strecha_mini_dir() / "fountain-P11"
    two = load_suite(f"images:{d}", gaps=2, limit=2, cache_directory=feature_cache)
    three = load_suite(f"images:{d}", gaps=3, limit=1, cache_directory=feature_cache)
    return [*two.pairs, *three.pairs]


def test_images_suite_pairs_and_buckets(feature_cache):
    d = realdata.strecha_mini_dir()
    # pair counts per gap follow from the scene sizes (8, 10, 11 images)
    plan = {g: sum(n - g for n in (8, 10, 11)) for g in (2, 3, 4)}
    scenes = realdata.find_scenes(d)
    assert [s.name for s in scenes] == ["Herz-Jesus-P8", "entry-P10", "fountain-P11"]
    suite = load_suite("images:strecha-mini", gaps="2-4", limit=3, cache_directory=feature_cache)
    assert suite.name == "images:strecha-mini"
    assert suite.buckets == ("gap 2", "gap 3", "gap 4")
    assert [(p.scene, p.image1, p.image2) for p in suite] == [
        ("Herz-Jesus-P8", "0000.jpg", "0002.jpg"), ("Herz-Jesus-P8", "0001.jpg", "0003.jpg"),
        ("Herz-Jesus-P8", "0002.jpg", "0004.jpg")]
    assert sum(plan.values()) == 60


def test_images_pair_fields(mini):
    p = mini[0]
    assert isinstance(p, realdata.ImagePair)
    n = p.n
    assert n == len(p.features1)  # plain NN: one match per keypoint of image 1
    assert 1500 <= n <= 2100
    assert p.xs.shape == (n, 4) and p.xs.dtype == np.float32
    assert p.kp1.shape == p.kp2.shape == (n, 5)
    assert p.desc1.shape == p.desc2.shape == (n, 128) and p.desc1.dtype == np.float32
    assert p.distances.shape == p.second_distances.shape == p.sampson_px.shape == (n,)
    assert np.all(p.distances <= p.second_distances)
    np.testing.assert_allclose(p.ratios, p.distances / p.second_distances, rtol=1e-5)
    assert p.hw1 == p.hw2 == (427, 640)
    assert p.bucket == "gap 2" and p.gap == 2
    # descriptors and distances agree
    d = np.linalg.norm(p.desc1 - p.desc2, axis=1)
    np.testing.assert_allclose(d, p.distances, rtol=1e-4, atol=1e-3)
    # normalized coordinates are K^-1 of the pixel ones
    x1 = np.linalg.solve(p.K1, np.c_[p.pts1, np.ones(n)].T).T[:, :2]
    np.testing.assert_allclose(p.xs[:, :2], x1, atol=1e-6)
    # pose from cameras.json: R_ij = R_j R_i^T, t_ij = t_j - R_ij t_i, unit length
    cams = _cams("fountain-P11")
    Ri, Rj = np.array(cams[p.image1]["R"]), np.array(cams[p.image2]["R"])
    t = np.array(cams[p.image2]["t"]) - Rj @ Ri.T @ np.array(cams[p.image1]["t"])
    np.testing.assert_allclose(p.R, Rj @ Ri.T, atol=1e-12)
    np.testing.assert_allclose(p.t, t / np.linalg.norm(t), atol=1e-12)
    assert p.f1 == pytest.approx(0.5 * (cams[p.image1]["K"][0][0] + cams[p.image1]["K"][1][1]))


def test_images_ground_truth_labels(mini):
    for p in mini:
        px1 = p.gt_inliers_px(1.0)
        # a real share of plain-NN matches are inliers, and they are the low-ratio ones
        assert 0.05 < px1.mean() < 0.6
        assert np.median(p.ratios[px1]) < np.median(p.ratios[~px1]) - 0.1
        # the protocol label (ys < 1e-4, ~5.8 px at f = 575) contains nearly all 1-px inliers
        assert np.mean(p.gt_inliers[px1]) > 0.99
        # both labels come from one E: the Sampson px of label outliers are large
        assert np.median(p.sampson_px[~p.gt_inliers]) > 5.0
    assert mini[2].gt_inliers_px(1.0).mean() < mini[0].gt_inliers_px(1.0).mean()


def test_images_ratio_and_mutual_are_subsets(feature_cache):
    d = realdata.strecha_mini_dir() / "fountain-P11"
    kw = {"gaps": 2, "limit": 1, "cache_directory": feature_cache}
    plain = load_suite(f"images:{d}", **kw).pairs[0]
    ratio = load_suite(f"images:{d}", ratio=0.8, **kw).pairs[0]
    mutual = load_suite(f"images:{d}", mutual=True, **kw).pairs[0]
    keep = plain.distances < 0.8 * plain.second_distances
    np.testing.assert_array_equal(ratio.idx1, plain.idx1[keep])
    np.testing.assert_array_equal(ratio.idx2, plain.idx2[keep])
    np.testing.assert_array_equal(mutual.idx1, plain.idx1[plain.mutuals > 0])
    assert ratio.inlier_ratio > 2 * plain.inlier_ratio
    assert ratio.gt_inliers_px(1.0).mean() > plain.gt_inliers_px(1.0).mean()


def test_features_are_cached_by_content(tmp_path, monkeypatch):
    src = realdata.strecha_mini_dir() / "fountain-P11" / "0000.jpg"
    img = tmp_path / "a.jpg"
    img.write_bytes(src.read_bytes())
    f = realdata.extract_features(img, 300, cache_directory=tmp_path / "c")
    files = list((tmp_path / "c" / "image-features").glob("*.npz"))
    assert len(files) == 1 and len(f) == 300
    assert f.keypoints.shape == (300, 5) and f.descriptors.shape == (300, 128)

    def no_sift(*a, **k):
        raise AssertionError("SIFT ran although the features are cached")

    monkeypatch.setattr(cv2, "SIFT_create", no_sift)
    g = realdata.extract_features(img, 300, cache_directory=tmp_path / "c")
    np.testing.assert_array_equal(f.keypoints, g.keypoints)
    np.testing.assert_array_equal(f.descriptors, g.descriptors)
    with pytest.raises(AssertionError, match="SIFT ran"):  # other params: another key
        realdata.extract_features(img, 301, cache_directory=tmp_path / "c")
    img.write_bytes((realdata.strecha_mini_dir() / "fountain-P11" / "0001.jpg").read_bytes())
    with pytest.raises(AssertionError, match="SIFT ran"):  # other content: another key
        realdata.extract_features(img, 300, cache_directory=tmp_path / "c")


def test_lafs_follow_the_adalam_convention(mini):
    from kornia.feature import get_laf_center, get_laf_orientation, get_laf_scale

    f = mini[0].features1
    lafs = f.lafs()
    assert tuple(lafs.shape) == (1, len(f), 2, 3)
    np.testing.assert_allclose(get_laf_center(lafs)[0].numpy(), f.keypoints[:, :2], atol=1e-4)
    np.testing.assert_allclose(get_laf_scale(lafs)[0, :, 0, 0].numpy(), 6 * f.keypoints[:, 2],
                               rtol=1e-4)
    ori = get_laf_orientation(lafs)[0, :, 0].numpy()
    diff = (ori + f.keypoints[:, 3] + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(diff)) < 1e-2
    assert len(f.cv_keypoints()) == len(f)


def _scene(tmp_path, cameras, images=("0000.jpg", "0001.jpg", "0002.jpg")):
    src = realdata.strecha_mini_dir() / "fountain-P11"
    for n in images:
        (tmp_path / n).write_bytes((src / n).read_bytes())
    (tmp_path / "cameras.json").write_text(json.dumps({"cameras": cameras}))
    return tmp_path


def test_images_suite_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a directory"):
        load_suite(f"images:{tmp_path / 'nope'}")
    with pytest.raises(FileNotFoundError, match="no cameras.json"):
        load_suite(f"images:{tmp_path}")
    good = {k: v for k, v in _cams("fountain-P11").items() if k < "0003.jpg"}
    bad = json.loads(json.dumps(good))
    bad["0001.jpg"]["K"] = [[1, 0], [0, 1]]
    (tmp_path / "s1").mkdir()
    d = _scene(tmp_path / "s1", bad)
    with pytest.raises(ValueError, match=r"'0001.jpg' K must be finite numbers of shape \(3, 3\)"):
        load_suite(f"images:{d}")
    miss = json.loads(json.dumps(good))
    del miss["0002.jpg"]["t"]
    (tmp_path / "s2").mkdir()
    with pytest.raises(ValueError, match=r"missing key\(s\) \['t'\]"):
        load_suite(f"images:{_scene(tmp_path / 's2', miss)}")
    (tmp_path / "s3").mkdir()
    d3 = _scene(tmp_path / "s3", good)
    with pytest.raises(ValueError, match="no image pairs with gaps \\[3\\]"):
        load_suite(f"images:{d3}", gaps=3)
    for gaps in ("2,x", "0", [1.5], ""):
        with pytest.raises(ValueError, match="gaps"):
            load_suite(f"images:{d3}", gaps=gaps)
    with pytest.raises(ValueError, match="ratio"):
        load_suite(f"images:{d3}", ratio=1.5)
    with pytest.raises(ValueError, match="apply to 'images:' suites only"):
        load_suite("synthetic-tiny", gaps=2)


def test_parse_gaps():
    assert realdata.parse_gaps(None) == (2, 3, 4)
    assert realdata.parse_gaps("5,6") == (5, 6)
    assert realdata.parse_gaps("2-4,6") == (2, 3, 4, 6)
    assert realdata.parse_gaps(3) == (3,)
    assert realdata.parse_gaps([4, 2, 2]) == (2, 4)
    with pytest.raises(TypeError, match="gaps"):
        realdata.parse_gaps(2.0)


@pytest.mark.slow
def test_loader_reproduces_shared_poselib_baseline(shared_data):
    """The shared README: PoseLib 2.0.5 on plain NN, gaps 2-4, 1 px: mAP5 95.0, median 0.25
    deg (about 100 s on a busy 2-core machine: PoseLib runs up to 100k iterations)."""
    poselib = pytest.importorskip("poselib")
    from bclfilter.bench.metrics import summarize
    from bclfilter.geometry import pose_error_deg

    d = shared_data / "strecha"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    suite = load_suite(f"images:{d}")
    assert len(suite) == 60

    def cam(K, hw):
        return {"model": "PINHOLE", "width": hw[1], "height": hw[0],
                "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}

    recs = []
    for p in suite:
        pose, _ = poselib.estimate_relative_pose(p.pts1, p.pts2, cam(p.K1, p.hw1),
                                                 cam(p.K2, p.hw2), {"max_epipolar_error": 1.0})
        e_R, e_t = pose_error_deg(np.array(pose.R), np.array(pose.t), p.R, p.t)
        recs.append({"err_R": float(e_R), "err_t": float(e_t)})
    res = summarize(recs)
    med = float(np.median([max(r["err_R"], r["err_t"]) for r in recs]))
    print(f"PoseLib defaults, plain NN, gaps 2-4: mAP5 {100 * res['mAP5']:.1f}, median {med:.2f}")
    assert 100 * res["mAP5"] > 88.0  # measured 95.0
    assert med < 0.5  # measured 0.25


def test_covisible_pairs_come_from_the_scenes_pairs_json(tmp_path, feature_cache):
    (tmp_path / "s").mkdir()
    d = _scene(tmp_path / "s", {k: v for k, v in _cams("fountain-P11").items() if k < "0004.jpg"},
               images=("0000.jpg", "0001.jpg", "0002.jpg", "0003.jpg"))
    with pytest.raises(FileNotFoundError, match="pairs.json"):
        load_suite(f"images:{d}", gaps="covisible")
    listed = [["0000.jpg", "0003.jpg"], ["0001.jpg", "0002.jpg"]]
    (d / "pairs.json").write_text(json.dumps({"pairs": [{"images": p, "overlap": 0.5}
                                                        for p in listed]}))
    suite = load_suite(f"images:{d}", gaps="covisible", cache_directory=feature_cache)
    assert suite.buckets == ("s",)                  # one bucket per scene
    assert [[p.image1, p.image2] for p in suite] == listed
    assert {p.bucket for p in suite} == {"s"}
    (d / "pairs.json").write_text(json.dumps({"pairs": [{"images": ["0000.jpg", "0009.jpg"]}]}))
    with pytest.raises(ValueError, match="0009.jpg"):
        load_suite(f"images:{d}", gaps="covisible")
