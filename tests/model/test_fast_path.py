"""The fast path computes the same function as the literal (reference) formulation.

Float32 top-k choices are chaotic at near-ties (a 1e-7 rounding difference swaps two
neighbours or two pruned points and the random weights amplify it), so the full-network
comparison that must be identical is made in float64, where both paths agree to ~1e-12; in
float32 the first pruning module (before any top-k pruning) is compared element-wise.
"""

import copy

import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig, from_official
from bclfilter.model.graph_conv import GroupedGraphConv, knn_indices, knn_indices_chunked
from tests.helpers import random_correspondences, randomize_batchnorm


@pytest.fixture
def model(shared_reference_or_none):
    """The official-layout random checkpoint when ../shared is present, else seeded weights
    with random BatchNorm statistics."""
    ref = shared_reference_or_none
    path = ref / "official_layout_random_checkpoint.pth" if ref is not None else None
    m = BCLNet(BCLNetConfig())
    if path is not None and path.exists():
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        m.load_state_dict(from_official(m, ckpt["state_dict"]), strict=True)
    else:
        torch.manual_seed(0)
        randomize_batchnorm(m)
    return m.eval()


def _inputs(n, b=1, seed=0, dtype=torch.float32):
    return random_correspondences(b, n, seed, dtype)


def _run(model, impl, x):
    with torch.no_grad():
        return model.set_impl(impl)(x)


@pytest.mark.parametrize("n,b", [(256, 2), (600, 1)])
def test_same_network_in_float64(model, n, b):
    m = copy.deepcopy(model).double()
    x = _inputs(n, b=b, dtype=torch.float64)
    ref, fast = _run(m, "reference", x), _run(m, "fast", x)
    for a, b in zip(ref.kept, fast.kept):
        assert torch.equal(a, b)                                     # same pruning choices
    for a, b in zip(ref.logits, fast.logits):
        assert (a - b).abs().max() <= 1e-8
    assert torch.allclose(ref.residuals, fast.residuals, rtol=1e-8, atol=1e-12)
    assert torch.allclose(ref.E_hat, fast.E_hat, atol=1e-10)


def test_first_module_close_in_float32(model):
    """Float32: before any pruning, the logits agree closely. Not bit-for-bit: a k-NN near-tie
    that rounds the other way changes one point's neighbours, and BCMA's channel attention
    spreads that ~1e-5 change over every point."""
    x = _inputs(500).transpose(1, 2)
    with torch.no_grad():
        ref = model.set_impl("reference").pruning_0(x)
        fast = model.set_impl("fast").pruning_0(x)
    for a, b in zip(ref[1:], fast[1:]):                              # logits w0, w1
        d = (a - b).abs() / (1 + a.abs())
        assert (d <= 1e-3).float().mean() >= 0.99
        assert d.median() <= 1e-4


def test_neighbour_indices_identical_inside_the_network(model):
    """The k-NN graphs the graph convolutions build: capture each graph conv's input."""
    inputs = []
    hooks = [m.register_forward_pre_hook(lambda mod, args: inputs.append(args[0]))
             for m in model.modules() if isinstance(m, GroupedGraphConv)]
    try:
        _run(model, "fast", _inputs(600))
    finally:
        for h in hooks:
            h.remove()
    assert len(inputs) == 16
    for f, k in zip(inputs, [9] * 8 + [6] * 8):
        assert torch.equal(knn_indices(f, k), knn_indices_chunked(f, k))


@pytest.mark.parametrize("n,chunk", [(50, None), (777, 100), (2000, 512), (1700, 1700)])
def test_chunked_knn_equals_unchunked(n, chunk):
    g = torch.Generator().manual_seed(n)
    f = torch.randn(2, 128, n, generator=g)
    for k in (6, 9):
        ref = knn_indices(f, k)
        got = knn_indices_chunked(f, k, chunk=chunk)
        d = torch.cdist(f.transpose(1, 2), f.transpose(1, 2))
        # Same neighbour distances everywhere; same indices wherever no exact float tie
        # decides the order (top-k defines no order among equal values).
        assert torch.equal(torch.gather(d, 2, ref), torch.gather(d, 2, got))
        assert (ref == got).all(-1).float().mean() >= 0.998


def test_chunked_knn_with_duplicate_points():
    f = torch.randn(1, 16, 1600, generator=torch.Generator().manual_seed(1))
    f[..., 10] = f[..., 20]
    f[..., 30] = f[..., 20]
    idx = knn_indices_chunked(f, 9)
    assert set(idx[0, 20, :3].tolist()) == {10, 20, 30}
    assert idx[0, 5, 0] == 5


def test_gradients_match_reference():
    torch.manual_seed(0)
    m = randomize_batchnorm(BCLNet(BCLNetConfig(clusters=8))).double().train()
    x = _inputs(96, b=2, dtype=torch.float64)
    grads = {}
    for impl in ("reference", "fast"):
        mm = copy.deepcopy(m).set_impl(impl)
        out = mm(x)
        loss = sum(lg.pow(2).mean() for lg in out.logits) + out.residuals.mean()
        loss.backward()
        grads[impl] = {k: p.grad for k, p in mm.named_parameters() if p.grad is not None}
        bn = [b for b in mm.modules() if isinstance(b, torch.nn.BatchNorm2d)][0]
        grads[impl]["running_mean"] = bn.running_mean.clone()
    assert grads["reference"].keys() == grads["fast"].keys()
    for k, g in grads["reference"].items():
        # A bias right before a training-mode BatchNorm has an exactly-zero gradient in theory
        # (rounding noise ~1e-17 in practice): compare those absolutely.
        rel = (g - grads["fast"][k]).norm() / g.norm().clamp_min(1e-9)
        assert rel <= 1e-3, k


def test_impl_switch_validates_and_keeps_state_dict():
    m = BCLNet(BCLNetConfig(clusters=8), impl="reference")
    keys = list(m.state_dict())
    assert list(m.set_impl("fast").state_dict()) == keys
    with pytest.raises(ValueError, match="impl"):
        m.set_impl("turbo")


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
def test_group_sums_match_the_definition(dtype):
    import bclfilter.model.graph_conv as gc

    g = torch.Generator().manual_seed(0)
    taps = torch.randn(50, 8, generator=g).to(dtype)
    rows = torch.randint(0, 50, (30, 3), generator=g)
    want = torch.stack([taps[r].double().sum(dim=0) for r in rows])     # the definition
    want_grad = torch.zeros(50, 8, dtype=torch.float64).index_add_(
        0, rows.reshape(-1), torch.ones(90, 8, dtype=torch.float64))  # d(sum of outputs)/d taps
    tol = 1e-12 if dtype == torch.float64 else 0.05
    t = taps.clone().requires_grad_(True)
    out = gc.group_sums(t, rows)
    assert out.shape == (30, 8) and out.dtype == dtype
    assert torch.allclose(out.double(), want, atol=tol)
    out.sum().backward()
    assert torch.equal(t.grad.double(), want_grad)
