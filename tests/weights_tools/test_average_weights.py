import pytest
import torch

from bclfilter import load_model
from bclfilter.model import BCLNet, BCLNetConfig
from weights_tools.average_weights import average_states, main


def _save(path, seed, **extra):
    torch.manual_seed(seed)
    m = BCLNet(BCLNetConfig(clusters=8))
    for b in m.buffers():              # distinct BatchNorm statistics per file
        if b.is_floating_point():
            b.uniform_(0.5, 1.5)
    torch.save({"model": m.state_dict(), "config": m.config.to_dict(), **extra}, path)
    return m.state_dict()


def test_mean_of_parameters_and_statistics_last_counters(tmp_path):
    a = _save(tmp_path / "a.pt", 0, step=10)
    b = _save(tmp_path / "b.pt", 1, step=20)
    out, meta = average_states([tmp_path / "a.pt", tmp_path / "b.pt"])
    assert meta["step"] == 20
    for k in a:
        if a[k].is_floating_point():
            torch.testing.assert_close(out[k], (a[k] + b[k]) / 2)
        else:
            assert torch.equal(out[k], b[k])
    assert main([str(tmp_path / "a.pt"), str(tmp_path / "b.pt"), "--out",
                 str(tmp_path / "m.pt")]) == 0
    model = load_model(tmp_path / "m.pt")          # loads strictly with the stored config
    torch.testing.assert_close(model.state_dict()["pruning_1.head_linear.bias"],
                               out["pruning_1.head_linear.bias"])


def test_mismatched_files_and_a_single_file_are_refused(tmp_path):
    _save(tmp_path / "a.pt", 0)
    torch.manual_seed(0)
    other = BCLNet(BCLNetConfig(clusters=16))
    torch.save({"model": other.state_dict(), "config": other.config.to_dict()}, tmp_path / "c.pt")
    with pytest.raises(ValueError, match="shapes differ|config differs"):
        average_states([tmp_path / "a.pt", tmp_path / "c.pt"])
    with pytest.raises(ValueError, match="at least two"):
        average_states([tmp_path / "a.pt"])
