"""bclfilter.devices: "auto" picks what exists; a bogus or absent device is a ValueError naming
the devices this machine has, at every entry point that takes one."""

import pytest
import torch

import bclfilter
from bclfilter import BCLFilter, load_model
from bclfilter.devices import available_devices, resolve_device
from tests.helpers import K0, fixed_pose_scene


def test_names_and_devices_resolve_to_what_exists():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    auto = resolve_device("auto")
    assert resolve_device(None) == auto and str(auto).split(":")[0] in ("cuda", "mps", "cpu")
    assert (auto.type == "cuda") == torch.cuda.is_available()
    assert "cpu" in available_devices()
    assert all(d.startswith(("cpu", "cuda:", "mps")) for d in available_devices())


def test_bogus_and_absent_devices_raise_naming_what_exists():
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


def test_every_entry_point_checks_its_device():
    p1, p2, *_ = fixed_pose_scene()
    with pytest.raises(ValueError, match="bogus"):
        BCLFilter(device="bogus")
    with pytest.raises(ValueError, match="bogus"):
        load_model(device="bogus")
    with pytest.raises(ValueError, match="bogus"):
        bclfilter.find_essential_bcl(p1, p2, K0, device="bogus")
