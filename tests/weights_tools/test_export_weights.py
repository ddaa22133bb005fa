"""weights_tools.export_weights: the digest it writes, and changing the parameter-free config
of an exported file."""

import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.weights import WeightsError, load_model, state_digest
from weights_tools.export_weights import add_digest, configure, main, parse_config_settings


@pytest.fixture()
def exported(tmp_path):
    torch.manual_seed(0)
    model = BCLNet(BCLNetConfig(eight_point="conditioned"))
    half = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    path = tmp_path / "w.pt"
    torch.save({"model": half, "config": model.config.to_dict(),
                "meta": {"sha256": state_digest(half), "step": 7}}, path)
    return path, half


def test_settings_parse_as_json_values_or_strings():
    assert parse_config_settings(["irls_steps=10", "irls_final_threshold=1e-7",
                                  "eight_point=official"]) == {
        "irls_steps": 10, "irls_final_threshold": 1e-7, "eight_point": "official"}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_config_settings(["irls_steps"])


def test_configure_changes_the_config_and_keeps_tensors_digest_and_meta(exported):
    path, half = exported
    new = configure(path, {"irls_steps": 10, "irls_final_threshold": 1e-7})
    assert new["irls_steps"] == 10 and new["eight_point"] == "conditioned"
    obj = torch.load(path, weights_only=True)
    assert all(torch.equal(obj["model"][k], half[k]) for k in half)
    assert obj["meta"]["sha256"] == state_digest(half) and obj["meta"]["step"] == 7
    assert obj["meta"]["config_changes"] == [{"irls_final_threshold": [1e-7, 1e-7],
                                              "irls_steps": [0, 10]}]
    model = load_model(path)
    assert model.config.irls_steps == 10 and len(model.config.irls_thresholds) == 10
    # a file written before a field existed records it as absent
    del obj["config"]["irls_steps"]
    torch.save(obj, path)
    configure(path, {"irls_steps": 2})
    assert torch.load(path, weights_only=True)["meta"]["config_changes"][-1] == {
        "irls_steps": [None, 2]}


def test_configure_refuses_shape_fields_and_bad_values(exported):
    path, _ = exported
    with pytest.raises(ValueError, match="parameter-free"):
        configure(path, {"channels": 64})
    with pytest.raises(ValueError, match="irls_steps"):
        configure(path, {"irls_steps": -2})
    assert torch.load(path, weights_only=True)["config"]["irls_steps"] == 0   # untouched
    plain = path.with_name("state_dict.pt")
    torch.save(torch.load(path, weights_only=True)["model"], plain)   # not an exported file
    with pytest.raises(ValueError, match="expected an exported weights file"):
        configure(plain, {"irls_steps": 1})


def test_cli_configure_needs_a_setting(exported, capsys):
    path, _ = exported
    with pytest.raises(SystemExit):
        main(["--configure", str(path)])
    assert "--set" in capsys.readouterr().err
    assert main(["--configure", str(path), "--set", "irls_steps=3"]) == 0
    assert load_model(path).config.irls_steps == 3


def test_configure_sets_the_kept_points_floor(exported):
    path, _ = exported
    assert configure(path, {"min_kept": 384})["min_kept"] == 384
    model = load_model(path)
    assert model.config.min_kept == 384 and model.config.kept_sizes(363) == (363, 363)
    with pytest.raises(ValueError, match="parameter-free"):
        configure(path, {"clusters": 8})


def test_add_digest_writes_the_tensors_digest_and_keeps_them(tmp_path):
    state = {k: v.half() if v.is_floating_point() else v
             for k, v in BCLNet(BCLNetConfig()).state_dict().items()}
    path = tmp_path / "w.pt"
    torch.save({"model": state, "config": BCLNetConfig().to_dict(), "meta": {"note": "x"}}, path)
    digest = add_digest(path)
    obj = torch.load(path, weights_only=True)
    assert obj["meta"] == {"note": "x", "sha256": digest} and digest == state_digest(state)
    assert all(torch.equal(obj["model"][k], state[k]) for k in state)
    load_model(path)
    obj["model"]["pruning_0.stem.conv.bias"][0] += 1
    torch.save(obj, path)
    with pytest.raises(WeightsError, match="SHA-256"):
        load_model(path)
