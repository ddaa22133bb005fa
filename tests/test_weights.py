"""bclfilter.weights: the shipped file (present, small, fp16, with a digest), shipped and retired
names, overrides by path and ``$BCLFILTER_WEIGHTS``, and strict loading: every bad file is a
``WeightsError`` naming it."""

import os
import stat
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import bclfilter
from bclfilter import BCLFilter, BCLNet, BCLNetConfig, WeightsError, load_model
from bclfilter import weights as weights_mod
from bclfilter.api import core as api
from bclfilter.bench.evaluation import evaluate_network_only
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
from bclfilter.weights import (
    DEFAULT_WEIGHTS,
    ENV_VAR,
    RETIRED,
    SHIPPED,
    default_weights_path,
    resolve_weights,
    state_digest,
)
from tests.helpers import K0, fixed_pose_scene

KEY = "pruning_1.head_linear.bias"

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(autouse=True)
def _no_env_weights(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setattr(api, "_DEFAULT_FILTERS", {})


def save_weights(path, state, config=None, meta=None):
    obj = {"model": state, "config": (config or BCLNetConfig()).to_dict()
           if not isinstance(config, dict) else config, "meta": meta or {}}
    torch.save(obj, path)
    return path


def _flip(src, dst, n, seed, start=0):
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(seed)
    for i in rng.integers(start, len(data), n):
        data[i] ^= 1 << int(rng.integers(8))
    dst.write_bytes(bytes(data))
    return dst


# -------------------------------------------------------------------------- the shipped file


def test_default_weights_are_shipped_small_and_fp16():
    assert DEFAULT_WEIGHTS.is_file(), f"{DEFAULT_WEIGHTS} missing from the package"
    assert DEFAULT_WEIGHTS.stat().st_size <= 11_000_000
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    floats = [v for v in obj["model"].values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)


def test_shipped_weights_carry_a_digest_that_matches():
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    assert obj["meta"]["sha256"] == state_digest(obj["model"])


def test_v2_is_the_default_and_holds_the_ema_of_a_conditioned_run():
    assert DEFAULT_WEIGHTS == resolve_weights("v2")
    assert DEFAULT_WEIGHTS.name == SHIPPED["v2"]
    assert load_model().config.eight_point == "conditioned"
    meta = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)["meta"]
    assert meta["weights"] == "ema" and meta["step"] >= 5000


def test_load_model_default_is_strict_eval_float32():
    model = load_model()
    assert not model.training
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert model.config == BCLNetConfig.from_dict(
        torch.load(DEFAULT_WEIGHTS, weights_only=True)["config"])


def test_shipped_weights_beat_random_weights_on_a_fixed_suite(shipped_model, random_model):
    pairs = generate_pairs(20261214, 8, SyntheticConfig.from_dict(
        {"n_points": 1000, "inlier_ratio": 0.3}))
    data = ([p.xs for p in pairs], [p.ys for p in pairs], [p.R for p in pairs],
            [p.t for p in pairs])
    trained = evaluate_network_only(shipped_model, *data)
    untrained = evaluate_network_only(random_model, *data)
    assert trained["f1"] > untrained["f1"] + 0.2
    assert np.isfinite(trained["median_err_R"])
    assert trained["median_err_R"] < untrained["median_err_R"]


def test_shipped_file_without_digest_is_refused(tmp_path, monkeypatch):
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    obj["meta"].pop("sha256")
    torch.save(obj, tmp_path / "shipped.pt")
    monkeypatch.setattr(weights_mod, "DEFAULT_WEIGHTS", tmp_path / "shipped.pt")
    with pytest.raises(WeightsError, match="no SHA-256 digest"):
        load_model()


# ------------------------------------------------------------------ names, paths, overrides


def test_shipped_names_load_the_shipped_files(tmp_path, monkeypatch):
    assert "v2" in SHIPPED
    for name, file in SHIPPED.items():
        path = resolve_weights(name)
        assert path.name == file and path.is_file()
        assert resolve_weights(Path(file).stem) == path
        by_name, by_path = load_model(name), load_model(path)
        for k, v in by_path.state_dict().items():
            assert torch.equal(by_name.state_dict()[k], v)
    # the environment variable takes names: with the default moved elsewhere, "v2" still
    # names the shipped file
    monkeypatch.setattr(weights_mod, "DEFAULT_WEIGHTS", tmp_path / "elsewhere.pt")
    monkeypatch.setenv(ENV_VAR, "v2")
    assert default_weights_path() == resolve_weights("v2") != tmp_path / "elsewhere.pt"
    monkeypatch.delenv(ENV_VAR)
    # a file of that name in the working directory wins over the shipped name
    monkeypatch.chdir(tmp_path)
    torch.save(BCLNet(BCLNetConfig()).state_dict(), tmp_path / "v2")
    assert resolve_weights("v2") == Path("v2")
    # an unknown name fails and lists the shipped names
    with pytest.raises(WeightsError, match=r"not found: v9 \(not a shipped name.*v2"):
        load_model("v9")


def test_a_retired_name_says_where_its_file_is():
    for name, (file, commit) in RETIRED.items():
        assert name not in SHIPPED
        for spec in (name, Path(file).stem):
            with pytest.raises(WeightsError, match=rf"no longer ship.*git show {commit}:"):
                load_model(spec)


def test_env_var_and_path_override(tmp_path, monkeypatch):
    torch.manual_seed(0)
    other = BCLNet(BCLNetConfig())
    path = tmp_path / "mine.pt"
    torch.save(other.state_dict(), path)
    assert not torch.equal(other.state_dict()[KEY], load_model().state_dict()[KEY])
    monkeypatch.setenv(ENV_VAR, str(path))
    assert default_weights_path() == path
    assert torch.equal(load_model().state_dict()["pruning_0.stem.conv.weight"],
                       other.state_dict()["pruning_0.stem.conv.weight"])
    monkeypatch.delenv(ENV_VAR)
    assert default_weights_path() == DEFAULT_WEIGHTS
    assert torch.equal(load_model(path).state_dict()[KEY], other.state_dict()[KEY])


class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/bclfilter_payload_ran",))


@pytest.mark.parametrize("kind", ["missing", "corrupt", "malicious"])
def test_a_bad_file_raises_through_every_entry_point(tmp_path, monkeypatch, kind):
    """By path or by ``$BCLFILTER_WEIGHTS``: load_model, BCLFilter and find_essential_bcl
    raise, a pickle payload never runs."""
    path = tmp_path / f"{kind}.pt"
    if kind == "corrupt":
        path.write_bytes(b"not a torch file")
    elif kind == "malicious":
        torch.save({"model": _Payload()}, path)
    match = "not found" if kind == "missing" else "could not read"
    with pytest.raises(WeightsError, match=match):
        load_model(path)
    with pytest.raises(WeightsError, match=match):
        BCLFilter(weights=path)
    monkeypatch.setenv(ENV_VAR, str(path))
    p1, p2, *_ = fixed_pose_scene()
    with pytest.raises(WeightsError, match=match):
        bclfilter.find_essential_bcl(p1, p2, K0)
    with pytest.raises(WeightsError, match=match):
        BCLFilter()
    assert not os.path.exists("/tmp/bclfilter_payload_ran")


def test_what_is_not_a_regular_file_is_named(tmp_path):
    with pytest.raises(WeightsError, match="is a directory"):
        load_model(tmp_path)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(WeightsError, match="is a FIFO"):
        load_model(fifo)  # must not block opening it
    with pytest.raises(WeightsError, match="is a character device"):
        load_model("/dev/null")


# ------------------------------------------------------------------------ integrity, fit


def test_byte_flipped_shipped_weights_fail_with_weights_error(tmp_path):
    for seed in range(3):  # 64 random flips anywhere
        with pytest.raises(WeightsError):
            load_model(_flip(DEFAULT_WEIGHTS, tmp_path / f"flip{seed}.pt", 64, seed))
    # one flip inside the tensor data (past the first 64 KiB of zip/pickle headers)
    with pytest.raises(WeightsError, match="SHA-256"):
        load_model(_flip(DEFAULT_WEIGHTS, tmp_path / "one.pt", 1, 7, start=1 << 16))


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_at_load_and_by_bclfilter(tmp_path, value):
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


def test_missing_unexpected_and_mismatched_tensors_are_named(tmp_path):
    state = BCLNet(BCLNetConfig()).state_dict()
    state.pop("pruning_0.stem.conv.weight")
    state["extra.weight"] = torch.zeros(1)
    partial = tmp_path / "partial.pt"
    torch.save(state, partial)
    with pytest.raises(WeightsError, match="pruning_0.stem.conv.weight") as err:
        load_model(partial)
    assert "extra.weight" in str(err.value)
    other = tmp_path / "indoor.pt"
    torch.save(BCLNet(BCLNetConfig(clusters=250)).state_dict(), other)
    with pytest.raises(WeightsError, match="shape"):
        load_model(other, config=BCLNetConfig(clusters=150))


@pytest.mark.parametrize("bad,msg", [({"channels": -4}, "channels must lie in"),
                                     ({"clusters": 10**8}, "clusters must lie in"),
                                     ({"channels": 6}, "multiple of 4"),
                                     ({"heads": 0}, "heads"), ({"knn": [9, 10**6]}, "knn"),
                                     ({"ratio": float("nan")}, "ratio"),
                                     ({"reduction": "4"}, "reduction")])
def test_absurd_configs_fail_before_allocation_and_name_the_file(tmp_path, bad, msg):
    cfg = {**BCLNetConfig().to_dict(), **bad}
    path = save_weights(tmp_path / "absurd.pt", {"x": torch.zeros(1)}, cfg)
    t0 = time.perf_counter()
    with pytest.raises(WeightsError, match=msg) as err:
        load_model(path)
    assert str(path) in str(err.value) and time.perf_counter() - t0 < 5


def test_unknown_config_keys_name_the_file(tmp_path):
    path = save_weights(tmp_path / "cfg.pt", {"x": torch.zeros(1)},
                        {**BCLNetConfig().to_dict(), "colour": "red"})
    with pytest.raises(WeightsError, match=f"{path}.*unknown BCLNetConfig keys"):
        load_model(path)
