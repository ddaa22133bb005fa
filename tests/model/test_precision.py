"""The precision setting (fp32 / bf16 / auto), its float32 islands, the accuracy guard, and
the torch.compile wrapper's eager fallback."""

import copy
import warnings

import numpy as np
import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.model import compiled as compiled_mod
from bclfilter.model import precision as precision_mod
from bclfilter.model.graph_conv import GroupedGraphConv, knn_graph, knn_indices_chunked
from tests.helpers import random_correspondences, randomize_batchnorm

SMALL = BCLNetConfig(clusters=8)


@pytest.fixture
def small_model():
    torch.manual_seed(0)
    return randomize_batchnorm(BCLNet(SMALL), affine=False).eval()


def _inputs(n, b=1, seed=0):
    return random_correspondences(b, n, seed)


def _kept_agreement(a, b, i):
    return np.mean([len(set(x.tolist()) & set(y.tolist())) / len(x)
                    for x, y in zip(a.kept[i], b.kept[i])])


# ------------------------------------------------------------------------------- the setting

def test_precision_values_are_checked():
    with pytest.raises(ValueError, match="precision must be one of"):
        BCLNet(SMALL, precision="fp16")
    m = BCLNet(SMALL)
    assert m.precision == "auto"
    assert m.set_precision("bf16") is m and m.precision == "bf16"
    with pytest.raises(ValueError, match="got 'half'"):
        m.set_precision("half")


def test_resolution(monkeypatch):
    r = precision_mod.resolve_precision
    assert r("fp32", "cpu") == "fp32" and r("bf16", "cpu") == "bf16"
    monkeypatch.setattr(precision_mod, "bf16_supported", lambda device: True)
    monkeypatch.setattr(precision_mod, "AUTO_BF16_INFERENCE", False)
    monkeypatch.setattr(precision_mod, "AUTO_BF16_TRAINING", True)
    assert r("auto", "cpu") == "fp32" and r("auto", "cpu", training=True) == "bf16"
    monkeypatch.setattr(precision_mod, "AUTO_BF16_INFERENCE", True)
    assert r("auto", "cpu") == "bf16"
    monkeypatch.setattr(precision_mod, "bf16_supported", lambda device: False)
    assert r("auto", "cpu") == "fp32" and r("auto", "cpu", training=True) == "fp32"


def test_cpu_detection_matches_cpuinfo_flags():
    flags = precision_mod._cpu_flags()
    if not flags:
        pytest.skip("no /proc/cpuinfo flags here")
    assert precision_mod.cpu_has_bf16_units() == bool(flags & {"amx_bf16", "avx512_bf16"})


# ------------------------------------------------------------------------- float32 islands

def test_bf16_outputs_and_islands_are_float32(small_model):
    x = _inputs(256)
    with torch.no_grad():
        out = small_model.set_precision("bf16")(x)
    for t in out.logits + [out.E_hat, out.residuals, out.scores, out.eight_point_weights]:
        assert t.dtype == torch.float32
    # Pruning logits computed in float32: no bfloat16 ties among the 256 (resp. 128) values.
    assert out.logits[1].unique().numel() == 256
    assert out.logits[3].unique().numel() == 128
    assert torch.isfinite(out.residuals).all()


def test_first_layer_knn_graph_identical_under_bf16(small_model):
    """Guard part 1: the k-NN graph the first graph convolution builds under bf16 is the
    float32 graph of the features that reach it (neighbour search stays float32)."""
    seen = []
    first = next(m for m in small_model.modules() if isinstance(m, GroupedGraphConv))
    handle = first.register_forward_pre_hook(lambda mod, args: seen.append(args[0].detach()))
    try:
        with torch.no_grad():
            small_model.set_precision("bf16")(_inputs(300))
    finally:
        handle.remove()
    feats = seen[0]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        graph = knn_graph(feats, first.k)
    assert torch.equal(graph, knn_indices_chunked(feats.float(), first.k))


def test_knn_graph_ignores_autocast():
    f = torch.randn(2, 32, 700, generator=torch.Generator().manual_seed(1))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        inside = knn_graph(f, 9)
    assert torch.equal(inside, knn_indices_chunked(f, 9))


def test_float64_is_untouched_by_bf16(small_model):
    m = copy.deepcopy(small_model).double()
    x = _inputs(200).double()
    with torch.no_grad():
        a = m.set_precision("fp32")(x)
        b = m.set_precision("bf16")(x)       # autocast leaves float64 alone
    assert torch.equal(a.kept[1], b.kept[1])
    assert torch.allclose(a.logits[0], b.logits[0], rtol=0, atol=1e-12)


def test_bf16_training_step_gives_float32_gradients(small_model):
    m = small_model.train().set_precision("fp32")
    x = _inputs(128, b=2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(x)
    loss = sum(t.float().mean() for t in out.logits) + out.residuals.mean()
    loss.backward()
    grads = [p.grad for p in m.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)


# ------------------------------------------------------------------------------- the guard

def _shipped_or_skip():
    from bclfilter.weights import DEFAULT_WEIGHTS, load_model
    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip("no shipped weights file")
    return load_model()


def test_auto_keeps_the_float32_kept_sets():
    """Guard part 2 (default path): "auto" vs "fp32" on synthetic pairs of the generator,
    shipped weights: kept sets of both pruning modules agree on >= 98 % of the points."""
    from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
    model = _shipped_or_skip()
    recs = generate_pairs(11, 2, SyntheticConfig.from_dict({"n_points": 600}))
    x = torch.as_tensor(np.stack([r.xs for r in recs]), dtype=torch.float32)
    with torch.no_grad():
        ref = model.set_precision("fp32")(x)
        auto = model.set_precision("auto")(x)
    for i in (0, 1):
        assert _kept_agreement(ref, auto, i) >= 0.98


# ------------------------------------------------------------------------------- compile

class _Tiny(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(3, 2)

    def forward(self, x):
        if x.shape[-1] != 3:
            raise ValueError("expected (..., 3)")
        return self.lin(x)


def test_compile_unavailable_falls_back_with_a_warning(monkeypatch):
    monkeypatch.setattr(compiled_mod, "compile_supported", lambda d: (False, "no compiler"))
    m = _Tiny()
    with pytest.warns(RuntimeWarning, match="no compiler"):
        wrapped = compiled_mod.compile_model(m)
    assert not wrapped.compiled and wrapped.fallback_reason == "no compiler"
    x = torch.randn(4, 3)
    assert torch.equal(wrapped(x), m(x))


def test_compile_failure_at_first_call_falls_back(monkeypatch):
    def broken(module, **kw):
        def call(*a, **k):
            raise RuntimeError("inductor exploded")
        return call
    monkeypatch.setattr(compiled_mod, "compile_supported", lambda d: (True, "test"))
    monkeypatch.setattr(torch, "compile", broken)
    m = _Tiny()
    wrapped = compiled_mod.compile_model(m)
    assert wrapped.compiled
    x = torch.randn(4, 3)
    with pytest.warns(RuntimeWarning, match="inductor exploded"):
        y = wrapped(x)
    assert torch.equal(y, m(x)) and not wrapped.compiled
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # warned once, then silently eager
        wrapped(x)


def test_compile_wrapper_passes_input_errors_through(monkeypatch):
    monkeypatch.setattr(compiled_mod, "compile_supported", lambda d: (True, "test"))
    monkeypatch.setattr(torch, "compile", lambda module, **kw: module)
    wrapped = compiled_mod.compile_model(_Tiny())
    with pytest.raises(ValueError, match="expected"):
        wrapped(torch.randn(2, 5))
    assert wrapped.compiled
