from pathlib import Path

import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig, from_official, official_key_map, to_official

KEYS_FILE = Path(__file__).parent / "data" / "official_state_dict_keys.txt"


def _official_keys():
    rows = {}
    for line in KEYS_FILE.read_text().splitlines():
        key, shape = line.split(" ", 1)
        rows[key] = tuple(int(s) for s in shape.strip("()").replace(",", " ").split())
    return rows


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return BCLNet(BCLNetConfig())


def test_key_map_covers_the_official_list_one_to_one(model):
    official = _official_keys()
    assert len(official) == 1160
    mapping = official_key_map(model)
    assert sorted(mapping.values()) == sorted(official)
    ours = model.state_dict()
    for key, off in mapping.items():
        assert ours[key].numel() == max(1, int(torch.tensor(official[off]).prod()))


def test_round_trip_is_identity(model):
    state = model.state_dict()
    off = to_official(model)
    for key, shape in _official_keys().items():
        assert tuple(off[key].shape) == shape, key
    back = from_official(model, off)
    assert back.keys() == state.keys()
    assert all(torch.equal(back[k], state[k]) for k in state)


def test_converted_state_loads_strictly_into_a_fresh_model(model):
    fresh = BCLNet(BCLNetConfig())
    fresh.load_state_dict(from_official(fresh, to_official(model)), strict=True)
    x = torch.rand(1, 64, 4)
    with torch.no_grad():
        assert torch.equal(fresh.eval()(x).logits[0], model.eval()(x).logits[0])


def test_module_prefix_is_stripped(model):
    off = {"module." + k: v for k, v in to_official(model).items()}
    assert len(from_official(model, off)) == 1160


def test_missing_and_unexpected_keys_are_listed(model):
    off = to_official(model)
    off.pop("ds_0.linear_0.bias")
    off["ds_9.extra"] = torch.zeros(1)
    with pytest.raises(ValueError, match=r"missing 1 keys: ds_0\.linear_0\.bias.*"
                                         r"unexpected 1 keys: ds_9\.extra"):
        from_official(model, off)


def test_shape_mismatch_is_named(model):
    off = to_official(model)
    off["ds_1.linear_2.weight"] = torch.zeros(3, 128, 1, 1)
    with pytest.raises(ValueError, match=r"ds_1\.linear_2\.weight.*\(3, 128, 1, 1\)"):
        from_official(model, off)


def test_cluster_count_mismatch_is_reported():
    indoor = BCLNet(BCLNetConfig.indoor())
    outdoor = BCLNet(BCLNetConfig.outdoor())
    with pytest.raises(ValueError, match="shape mismatch"):
        from_official(indoor, to_official(outdoor))
