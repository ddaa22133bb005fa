"""One test per item of issue 12 (crashes and silent bad results found by fuzzing).

Each test names the item it covers; the hypothesis suite in ``tests/test_fuzz.py`` explores
around them.
"""

import os
import stat
import time
import warnings

import cv2
import numpy as np
import pytest
import torch

import bclfilter
from bclfilter import BCLFilter, BCLNet, BCLNetConfig, WeightsError, api, cli, load_model
from bclfilter import weights as weights_mod
from bclfilter.api import BCLFilterWarning
from bclfilter.devices import available_devices, resolve_device
from bclfilter.weights import DEFAULT_WEIGHTS, ENV_VAR, state_digest

LEUVEN = cli.ASSETS
K0 = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    torch.set_num_threads(1)
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setattr(api, "_DEFAULT_FILTERS", {})


@pytest.fixture(scope="module")
def model():
    return load_model()


def rotation(axis, deg):
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def scene(n=200, t=(1.0, 0.1, 0.05), deg=5.0, outliers=0.3, noise=0.3, seed=0, planar=False):
    """Pixel correspondences of a random scene seen by K0 from two poses (x2 = R x1 + t)."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(4, 12, n) if not planar else
              np.full(n, 8.0)]
    R, t = rotation([0.2, 1, 0.1], deg), np.asarray(t, float)
    X2 = X @ R.T + t

    def project(P):
        h = P @ K0.T
        return h[:, :2] / h[:, 2:]

    p1, p2 = project(X), project(X2) + rng.normal(0, noise, (n, 2))
    bad = rng.random(n) < outliers
    p2[bad] = rng.uniform([0, 0], [640, 480], (int(bad.sum()), 2))
    return p1, p2, ~bad, R, t


def singular_values(E):
    return np.linalg.svd(E, compute_uv=False)


def assert_essential(E):
    s = singular_values(E)
    assert s[0] == pytest.approx(s[1], rel=1e-9) and s[2] < 1e-9 * s[0]
    assert np.linalg.norm(E) == pytest.approx(1.0)


def save_weights(path, state, config=None, meta=None):
    obj = {"model": state, "config": (config or BCLNetConfig()).to_dict()
           if not isinstance(config, dict) else config, "meta": meta or {}}
    torch.save(obj, path)
    return path


# ------------------------------------------------------ item: non-finite values, eight-point


@pytest.mark.parametrize("offset", [1e30, 1e20, 1e10])
def test_item_huge_offset_points_raise_value_error_not_linalg_error(model, offset):
    p1, p2, *_ = scene()
    with pytest.raises(ValueError, match="focal lengths from the principal point"):
        bclfilter.find_essential_bcl(p1 + offset, p2 + offset, K0, model=model)


def test_item_extreme_distortion_is_value_error_or_well_formed(model):
    p1, p2, *_ = scene()
    for d in ([1e30, 0, 0, 0, 0], [-1e12, 1e12, 0, 0, -1e12], [0, 0, 1e8, 1e8, 0]):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", BCLFilterWarning)
                E, mask = bclfilter.find_essential_bcl(p1, p2, K0, np.array(d, float), K0,
                                                       np.array(d, float), model=model)
        except ValueError as exc:
            assert "normalisation" in str(exc)
        else:
            assert mask.shape == (len(p1), 1) and (E is None or np.isfinite(E).all())


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_item_non_finite_weights_file_is_rejected_at_load(tmp_path, value):
    state = BCLNet(BCLNetConfig()).state_dict()
    state["pruning_0.stem.conv.weight"][0, 0] = value
    path = save_weights(tmp_path / "nan.pt", state)
    with pytest.raises(WeightsError, match="pruning_0.stem.conv.weight holds 1 NaN/inf"):
        load_model(path)
    model = BCLNet(BCLNetConfig()).eval()
    with torch.no_grad():
        next(model.parameters()).fill_(value)
    with pytest.raises(ValueError, match="NaN/inf"):
        BCLFilter(model)


# ------------------------------------------------------------------------- item: devices


def test_item_devices_bogus_and_absent_raise_value_error_naming_what_exists():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    auto = resolve_device("auto")
    assert resolve_device(None) == auto and str(auto).split(":")[0] in ("cuda", "mps", "cpu")
    with pytest.raises(ValueError, match=r"got 'bogus'; this machine has \['cpu'"):
        resolve_device("bogus")
    with pytest.raises(TypeError, match="device must be"):
        resolve_device(3)
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    with pytest.raises(ValueError, match="available"):
        resolve_device(f"cuda:{n}")  # one past the last (or any, without CUDA)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")
    p1, p2, *_ = scene()
    with pytest.raises(ValueError, match="bogus"):
        BCLFilter(device="bogus")
    with pytest.raises(ValueError, match="bogus"):
        load_model(device="bogus")
    with pytest.raises(ValueError, match="bogus"):
        bclfilter.find_essential_bcl(p1, p2, K0, device="bogus")
    assert "cpu" in available_devices()


# ------------------------------------------------------------------- item: config ranges


@pytest.mark.parametrize("bad,msg", [({"channels": -4}, "channels must lie in"),
                                     ({"clusters": 10**8}, "clusters must lie in"),
                                     ({"channels": 6}, "multiple of 4"),
                                     ({"heads": 0}, "heads"), ({"knn": [9, 10**6]}, "knn"),
                                     ({"ratio": float("nan")}, "ratio"),
                                     ({"reduction": "4"}, "reduction")])
def test_item_absurd_configs_fail_before_allocation_and_name_the_file(tmp_path, bad, msg):
    cfg = {**BCLNetConfig().to_dict(), **bad}
    path = save_weights(tmp_path / "absurd.pt", {"x": torch.zeros(1)}, cfg)
    t0 = time.perf_counter()
    with pytest.raises(WeightsError, match=msg) as err:
        load_model(path)
    assert str(path) in str(err.value) and time.perf_counter() - t0 < 5


# ---------------------------------------------------------------------- item: integrity


def test_item_shipped_weights_carry_a_digest_that_matches():
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    assert obj["meta"]["sha256"] == state_digest(obj["model"])


def _flip(src, dst, n, seed, start=0):
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(seed)
    for i in rng.integers(start, len(data), n):
        data[i] ^= 1 << int(rng.integers(8))
    dst.write_bytes(bytes(data))
    return dst


def test_item_byte_flipped_shipped_weights_fail_with_weights_error(tmp_path):
    for seed in range(3):  # 64 random flips, as in the issue
        with pytest.raises(WeightsError):
            load_model(_flip(DEFAULT_WEIGHTS, tmp_path / f"flip{seed}.pt", 64, seed))
    # one flip inside the tensor data (past the first 64 KiB of zip/pickle headers)
    with pytest.raises(WeightsError, match="SHA-256"):
        load_model(_flip(DEFAULT_WEIGHTS, tmp_path / "one.pt", 1, 7, start=1 << 16))


def test_item_export_tool_writes_a_digest_and_keeps_tensors(tmp_path):
    from weights_tools.export_weights import add_digest

    state = {k: v.half() if v.is_floating_point() else v
             for k, v in BCLNet(BCLNetConfig()).state_dict().items()}
    path = save_weights(tmp_path / "w.pt", state, meta={"note": "x"})
    digest = add_digest(path)
    obj = torch.load(path, weights_only=True)
    assert obj["meta"] == {"note": "x", "sha256": digest}
    assert all(torch.equal(obj["model"][k], state[k]) for k in state)
    load_model(path)
    obj["model"]["pruning_0.stem.conv.bias"][0] += 1
    torch.save(obj, path)
    with pytest.raises(WeightsError, match="SHA-256"):
        load_model(path)


def test_item_shipped_file_without_digest_is_refused(tmp_path, monkeypatch):
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    obj["meta"].pop("sha256")
    torch.save(obj, tmp_path / "shipped.pt")
    monkeypatch.setattr(weights_mod, "DEFAULT_WEIGHTS", tmp_path / "shipped.pt")
    with pytest.raises(WeightsError, match="no SHA-256 digest"):
        load_model()


# ------------------------------------------------------------- item: $BCLFILTER_WEIGHTS


class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/bclfilter_payload_ran",))


@pytest.mark.parametrize("kind", ["missing", "corrupt", "malicious"])
def test_item_env_var_naming_a_bad_file_raises(tmp_path, monkeypatch, kind):
    path = tmp_path / f"{kind}.pt"
    if kind == "corrupt":
        path.write_bytes(b"\x00" * 100)
    elif kind == "malicious":
        torch.save({"model": _Payload()}, path)
    monkeypatch.setenv(ENV_VAR, str(path))
    p1, p2, *_ = scene()
    with pytest.raises(WeightsError, match=kind if kind == "missing" else "could not read"
                       if kind != "missing" else ""):
        bclfilter.find_essential_bcl(p1, p2, K0)
    with pytest.raises(WeightsError):
        BCLFilter()
    assert not os.path.exists("/tmp/bclfilter_payload_ran")


def test_item_missing_shipped_file_still_falls_back_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setattr(weights_mod, "DEFAULT_WEIGHTS", tmp_path / "absent.pt")
    p1, p2, *_ = scene()
    with pytest.warns(BCLFilterWarning, match="no trained BCLNet weights"):
        E, mask = bclfilter.find_essential_bcl(p1, p2, K0)
    assert_essential(E)


# ------------------------------------------------------ item: directories, FIFOs, devices


def test_item_directory_fifo_and_dev_null_are_named(tmp_path):
    with pytest.raises(WeightsError, match="is a directory"):
        load_model(tmp_path)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(WeightsError, match="is a FIFO"):
        load_model(fifo)  # must not block opening it
    with pytest.raises(WeightsError, match="is a character device"):
        load_model("/dev/null")
    with pytest.raises(WeightsError, match="not found"):
        load_model(tmp_path / "nope.pt")


def test_item_config_errors_name_the_file(tmp_path):
    path = save_weights(tmp_path / "cfg.pt", {"x": torch.zeros(1)},
                        {**BCLNetConfig().to_dict(), "colour": "red"})
    with pytest.raises(WeightsError, match=f"{path}.*unknown BCLNetConfig keys"):
        load_model(path)


# ------------------------------------------------------------ item: maxIters, UsacParams, mask


def test_item_max_iters_beyond_int32_is_value_error(model):
    p1, p2, *_ = scene()
    for bad in (2**31, 10**12, 0, -1):
        with pytest.raises(ValueError, match="maxIters"):
            bclfilter.find_essential_bcl(p1, p2, K0, cv2.USAC_MAGSAC, 0.999, 1.0, bad,
                                         model=model)
        with pytest.raises(ValueError, match="maxIters"):
            bclfilter.filter_matches(p1, p2, np.c_[np.arange(200), np.arange(200)], K0,
                                     maxIters=bad, model=model)
    E, _ = bclfilter.find_essential_bcl(p1, p2, K0, cv2.USAC_MAGSAC, 0.999, 1.0, 2**31 - 1,
                                        model=model, refine=None)
    assert E is not None


@pytest.mark.parametrize("field,value", [("sampler", 17), ("score", -1), ("loMethod", 9),
                                         ("neighborsSearch", 5), ("final_polisher", 8),
                                         ("confidence", 1.5), ("threshold", -1.0),
                                         ("maxIterations", 0), ("loIterations", -2)])
def test_item_invalid_usac_params_are_value_errors(model, field, value):
    p1, p2, *_ = scene()
    params = cv2.UsacParams()
    setattr(params, field, value)
    with pytest.raises(ValueError, match=f"params.{field}"):
        bclfilter.find_essential_bcl(p1, p2, K0, K0, np.zeros(5), np.zeros(5), params,
                                     model=model)


def test_item_read_only_mask_fails_before_the_computation(model, monkeypatch):
    p1, p2, *_ = scene()
    mask = np.zeros((len(p1), 1), np.uint8)
    mask.flags.writeable = False

    def boom(*a, **k):
        raise AssertionError("the computation ran")

    monkeypatch.setattr(api, "estimate_normalized_batch", boom)
    with pytest.raises(ValueError, match="read-only"):
        bclfilter.find_essential_bcl(p1, p2, K0, mask=mask, model=model)


# ------------------------------------------------------------------------ item: the CLI

A, B = str(LEUVEN / "leuvenA.jpg"), str(LEUVEN / "leuvenB.jpg")


def _cli_cases(tmp):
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


def test_item_cli_user_errors_are_one_line_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(weights_mod, "DEFAULT_WEIGHTS", tmp_path / "absent.pt")
    monkeypatch.setattr(cli, "_sift_matches", lambda *a: pytest.fail("matched before checks"))
    cases = _cli_cases(tmp_path)
    assert len(cases) >= 19  # the 17 of the issue plus --focal 0 / -800
    for name, extra in cases.items():
        if "npz" in name:  # matching from an npz is no computation to skip
            monkeypatch.undo()
            monkeypatch.setattr(weights_mod, "DEFAULT_WEIGHTS", tmp_path / "absent.pt")
        rc = cli.main(["match", A, B, "--n-features", "200", "--max-iters", "200", *extra]
                      if "max-iters" not in name else ["match", A, B, *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2, name
        assert err and err[-1].startswith("bclfilter"), (name, err)
        assert "Traceback" not in "\n".join(err), name
        monkeypatch.setattr(cli, "_sift_matches",
                            lambda *a: pytest.fail("matched before checks"))


# --------------------------------------------------------------------- item: degenerate data


@pytest.mark.parametrize("case", ["identical", "collinear", "same image", "pure rotation"])
def test_item_degenerate_data_warns_and_says_so_in_info(model, case):
    p1, p2, _, R, _ = scene(outliers=0.0, noise=0.0 if case == "same image" else 0.2)
    if case == "identical":
        p1 = np.tile([[320.0, 240.0]], (len(p1), 1))
    elif case == "collinear":
        s = np.linspace(0, 1, len(p1))[:, None]
        p1 = np.c_[50 + 500 * s, 60 + 300 * s]
    elif case == "same image":
        p2 = p1.copy()
    else:
        H = K0 @ rotation([0.3, 1, 0], 4.0) @ np.linalg.inv(K0)
        h = np.c_[p1, np.ones(len(p1))] @ H.T
        p2 = h[:, :2] / h[:, 2:]
    with pytest.warns(BCLFilterWarning, match="degenerate|no essential matrix"):
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=model, return_info=True)
    assert mask.shape == (len(p1), 1) and mask.dtype == np.uint8
    assert E is None or info["degenerate"], info
    if E is not None:
        assert_essential(E)


def test_item_same_image_with_half_outliers_is_degenerate(model):
    """Found by the long fuzz profile (seed 32, N 32, half outliers, RANSAC): 8 identical
    points and 3 chance outliers supported E; the rotation explained 8 of 11 (< 80 %), so it
    went unflagged. Fewer than 5 support points off the rotation now flag it."""
    import test_fuzz as tf

    p1, p2, _, _ = tf.make_scene(32, 32, 0.5, "same")
    with pytest.warns(BCLFilterWarning, match="zero parallax"):
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, tf.K0, model=model,
                                                     refine="ransac", return_info=True)
    assert E is None or "fewer than 5" in info["degenerate"], info


def test_item_pure_rotation_with_a_small_support_is_degenerate(model):
    """Found by the long fuzz profile with v2's re-solves (seed 1, N 44, pure rotation, no
    outliers, network only, one thread): the re-solved E kept 6 inliers, too few for the
    rotation test on the support; the test now runs on all points then."""
    import test_fuzz as tf

    p1, p2, _, _ = tf.make_scene(1, 44, 0.0, "rotation")
    from bclfilter._checks import degeneracy

    x1n = (p1 - tf.K0[:2, 2]) / tf.K0[0, 0]
    x2n = (p2 - tf.K0[:2, 2]) / tf.K0[0, 0]
    six = np.zeros(44, bool)
    six[:6] = True
    assert "zero parallax" in degeneracy(x1n, x2n, six, 1.0 / tf.K0[0, 0])
    with pytest.warns(BCLFilterWarning, match="degenerate|no essential matrix"):
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, tf.K0, model=model, refine=None,
                                                     return_info=True)
    assert E is None or info["degenerate"] or info["fallback"], info


def test_item_a_good_scene_is_not_called_degenerate(model):
    for planar in (False, True):
        p1, p2, *_ = scene(seed=3, planar=planar)
        with warnings.catch_warnings():
            warnings.simplefilter("error", BCLFilterWarning)
            E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=model,
                                                         return_info=True)
        assert info["degenerate"] is None and mask.sum() >= 20


# ----------------------------------------------------------------- item: E always essential


@pytest.mark.parametrize("refine", ["magsac", "ransac", "lmeds", "prosac", "poselib", None,
                                    "few points"])
def test_item_returned_E_is_essential_on_every_path(model, refine):
    for seed in range(4):
        p1, p2, *_ = scene(seed=seed, outliers=0.5)
        if refine == "few points":  # below the network minimum: the fallback
            p1, p2 = p1[:20], p2[:20]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BCLFilterWarning)
            E, mask = bclfilter.find_essential_bcl(
                p1, p2, K0, model=model, refine="magsac" if refine == "few points" else refine)
        if E is not None:
            assert_essential(E)
            # the mask agrees with the returned E (OpenCV's test, over all points)
            info = bclfilter.find_essential_bcl(p1, p2, K0, model=model, return_info=True,
                                                refine="magsac" if refine == "few points"
                                                else refine)[2]
            x1 = api._normalise(p1, K0, None)
            x2 = api._normalise(p2, K0, None)
            np.testing.assert_array_equal(
                mask[:, 0] > 0, api.verify(E, x1, x2, info["threshold_normalized"]))


# --------------------------------------------------------------------- item: determinism


@pytest.mark.parametrize("refine", ["magsac", "ransac", "lmeds", "prosac", "poselib", None])
def test_item_repeated_calls_are_identical_for_a_thread_count(model, refine):
    p1, p2, *_ = scene(seed=5, outliers=0.5)
    runs = [bclfilter.find_essential_bcl(p1, p2, K0, model=model, refine=refine)
            for _ in range(3)]
    for E, mask in runs[1:]:
        np.testing.assert_array_equal(E, runs[0][0])
        np.testing.assert_array_equal(mask, runs[0][1])


def test_item_batch_equals_single_pair_in_float64():
    m64 = load_model().double()
    filt = BCLFilter(m64)
    pairs = [scene(seed=s, outliers=0.4)[:2] for s in range(4)]
    batch = filt.find_essential_batch([(a, b, K0) for a, b in pairs])
    for (a, b), (Eb, mb) in zip(pairs, batch):
        Es, ms = filt.find_essential(a, b, K0)
        np.testing.assert_array_equal(mb, ms)
        np.testing.assert_allclose(Eb, Es, atol=1e-9)


def test_item_same_image_with_many_outliers_is_still_flagged(model):
    """Found by the long fuzz profile (seed 32, N = 32, half outliers): the estimator's support
    (5+ points) shrank to 1 inlier under the projected E, and the zero-parallax test then
    looked at all points and said nothing."""
    from test_fuzz import make_scene  # the fuzz suite's scene generator, same example

    p1, p2, _, _ = make_scene(32, 32, 0.5, "same")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        E, mask, info = bclfilter.find_essential_bcl(p1, p2, K0, model=model, return_info=True)
    assert any(issubclass(w.category, BCLFilterWarning) for w in caught)
    assert E is None or info["degenerate"]
