"""The model is the official BCLNet: converted official-layout weights reproduce the official
forward's outputs (when ../shared is present), and our own committed vector guards
regressions everywhere.

Tolerances. The official vectors are one float32 realisation. Every k-NN search and top-k
pruning step turns a 1e-7 rounding difference at a near-tie into a different neighbour or a
swapped order, and the random checkpoint amplifies these: the official code itself, run on
this machine with 1 or 2 threads, deviates from the vectors by up to 1.7 in a logit and 38 in
a residual. So we assert what survives rounding: E_hat to 1e-4 (the issue's bound); module 0
logits element-wise; module 1 logits as order-insensitive sets (near-equal scores may swap
places in the top-k); the verification step exactly on the reference E_hat; and the model's
residuals within their sensitivity to E_hat.
"""

from pathlib import Path

import pytest
import torch

from bclfilter.geometry import symmetric_epipolar_distance
from bclfilter.model import BCLNet, BCLNetConfig, from_official

OWN_VECTOR = Path(__file__).parent / "data" / "bclnet_regression_vector.pt"


def _sign_aligned_diff(e, e_ref):
    return min((e - e_ref).abs().max().item(), (e + e_ref).abs().max().item())


@pytest.fixture
def official_model(shared_reference):
    path = shared_reference / "official_layout_random_checkpoint.pth"
    if not path.exists():
        pytest.skip(f"{path} not present")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    model = BCLNet(BCLNetConfig(clusters=150))
    model.load_state_dict(from_official(model, ckpt["state_dict"]), strict=True)
    return model.eval()


@pytest.mark.parametrize("n", [1000, 2000])
def test_reproduces_official_forward(official_model, shared_reference, n):
    case = torch.load(shared_reference / "official_forward_vectors.pt",
                      weights_only=True)["cases"][n]
    with torch.no_grad():
        out = official_model(case["x"][None])
    ours = [t[0] for t in out.logits]
    # Module 0: element-wise.
    for a, b in zip(ours[:2], case["logits"][:2]):
        d = (a - b).abs()
        assert (d <= 1e-4).float().mean() >= 0.995
        assert d.median() <= 2e-5
    # Module 1: as sets (near-tie order swaps in the top-k), nearly all within 1e-3.
    for a, b in zip(ours[2:], case["logits"][2:]):
        assert a.shape == b.shape
        d = (a.sort().values - b.sort().values).abs()
        assert (d <= 1e-3).float().mean() >= 0.99
        assert d.median() <= 1e-4
    # The end result: the essential matrix.
    assert _sign_aligned_diff(out.E_hat[0], case["e_hat"]) <= 1e-4
    # Full-size verification: exact on the reference E_hat ...
    ref_e = symmetric_epipolar_distance(case["x"][None], case["e_hat"][None])[0]
    assert torch.allclose(ref_e, case["residuals"], rtol=1e-5, atol=1e-9)
    # ... and the model's residuals within their sensitivity to a 1e-5 change of E_hat.
    rel = (out.residuals[0] - case["residuals"]).abs() / case["residuals"].clamp_min(1e-4)
    assert (rel <= 1e-3).float().mean() >= 0.95
    assert rel.max() <= 5e-2


def test_own_regression_vector():
    """A vector made by weights_tools/make_regression_vector.py with this code (float64)."""
    from weights_tools.make_regression_vector import build_model
    vec = torch.load(OWN_VECTOR, weights_only=True)
    model = build_model(vec["seed"], BCLNetConfig.from_dict(vec["config"]))
    with torch.no_grad():
        out = model(vec["x"])
    for a, b in zip(out.logits, vec["logits"]):
        assert torch.allclose(a, b, atol=1e-8, rtol=1e-8)
    for a, b in zip(out.kept, vec["kept"]):
        assert torch.equal(a, b)
    assert _sign_aligned_diff(out.E_hat[0], vec["E_hat"][0]) <= 1e-8
    assert torch.allclose(out.residuals, vec["residuals"], rtol=1e-6, atol=1e-12)
