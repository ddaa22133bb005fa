"""The shipped weights: present, strict to load, overridable, and better than random."""

from pathlib import Path

import numpy as np
import pytest
import torch

from bclfilter import BCLNet, BCLNetConfig, WeightsError, load_model
from bclfilter.data.synthetic import SyntheticConfig, generate_pairs
from bclfilter.evaluation import evaluate_network_only
from bclfilter.weights import DEFAULT_WEIGHTS, ENV_VAR, default_weights_path


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def test_default_weights_are_shipped_small_and_fp16():
    assert DEFAULT_WEIGHTS.is_file(), f"{DEFAULT_WEIGHTS} missing from the package"
    assert DEFAULT_WEIGHTS.stat().st_size <= 11_000_000
    obj = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    floats = [v for v in obj["model"].values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    assert (DEFAULT_WEIGHTS.parent / "MODEL_CARD.md").is_file()


def test_load_model_default_is_strict_eval_float32():
    model = load_model()
    assert not model.training
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert model.config == BCLNetConfig.from_dict(
        torch.load(DEFAULT_WEIGHTS, weights_only=True)["config"])


def test_env_var_and_path_override(tmp_path, monkeypatch):
    torch.manual_seed(0)
    other = BCLNet(BCLNetConfig())
    path = tmp_path / "mine.pt"
    torch.save(other.state_dict(), path)
    monkeypatch.setenv(ENV_VAR, str(path))
    assert default_weights_path() == path
    loaded = load_model()
    assert torch.equal(loaded.state_dict()["pruning_0.stem.conv.weight"],
                       other.state_dict()["pruning_0.stem.conv.weight"])
    monkeypatch.delenv(ENV_VAR)
    assert default_weights_path() == DEFAULT_WEIGHTS
    assert torch.equal(load_model(path).state_dict()["pruning_1.head_linear.bias"],
                       other.state_dict()["pruning_1.head_linear.bias"])


def test_shipped_versions_load_by_name(tmp_path, monkeypatch):
    from bclfilter.weights import SHIPPED, resolve_weights

    assert {"v1", "v2"} <= set(SHIPPED)
    for name, file in SHIPPED.items():
        path = resolve_weights(name)
        assert path.name == file and path.is_file()
        assert resolve_weights(Path(file).stem) == path
        by_name, by_path = load_model(name), load_model(path)
        for k, v in by_path.state_dict().items():
            assert torch.equal(by_name.state_dict()[k], v)
    v1 = load_model("v1").state_dict()
    monkeypatch.setenv(ENV_VAR, "v1")                   # the environment variable takes names
    assert default_weights_path() == resolve_weights("v1")
    assert torch.equal(load_model().state_dict()["pruning_1.head_linear.bias"],
                       v1["pruning_1.head_linear.bias"])
    monkeypatch.delenv(ENV_VAR)
    # a file of that name in the working directory wins over the shipped name
    monkeypatch.chdir(tmp_path)
    torch.save(BCLNet(BCLNetConfig()).state_dict(), tmp_path / "v1")
    assert resolve_weights("v1") == Path("v1")
    # an unknown name fails and lists the shipped names
    with pytest.raises(WeightsError, match=r"not found: v9 \(not a shipped name.*v1"):
        load_model("v9")


def test_corrupt_missing_and_mismatched_files_raise(tmp_path):
    with pytest.raises(WeightsError, match="not found"):
        load_model(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(WeightsError, match="could not read"):
        load_model(bad)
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


def test_shipped_weights_beat_random_weights_on_a_fixed_suite():
    pairs = generate_pairs(20261214, 8, SyntheticConfig.from_dict(
        {"n_points": 1000, "inlier_ratio": 0.3}))
    data = ([p.xs for p in pairs], [p.ys for p in pairs], [p.R for p in pairs],
            [p.t for p in pairs])
    torch.manual_seed(0)
    random_model = BCLNet(BCLNetConfig()).eval()
    trained = evaluate_network_only(load_model(), *data)
    untrained = evaluate_network_only(random_model, *data)
    assert trained["f1"] > untrained["f1"] + 0.2
    assert np.isfinite(trained["median_err_R"])
    assert trained["median_err_R"] < untrained["median_err_R"]


def test_v2_is_the_default_and_v1_stays_loadable():
    from bclfilter.weights import SHIPPED, resolve_weights

    assert DEFAULT_WEIGHTS == resolve_weights("v2")
    assert DEFAULT_WEIGHTS.name == SHIPPED["v2"]
    v1, v2 = load_model("v1"), load_model()
    assert v1.config.eight_point == "official" and v2.config.eight_point == "conditioned"
    key = "pruning_1.head_linear.bias"
    assert not torch.equal(v1.state_dict()[key], v2.state_dict()[key])
    meta = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)["meta"]
    assert meta["weights"] == "ema" and meta["step"] >= 5000
