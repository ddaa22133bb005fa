"""The model is the official BCLNet: converted official-layout weights reproduce the official
forward's outputs (when ../shared is present), and our own committed vector guards
regressions everywhere.

Tolerances. The official vectors are one float32 realisation. Every k-NN search and top-k
pruning step turns a 1e-7 rounding difference at a near-tie into a different neighbour or a
swapped order, and the random checkpoint amplifies these: the official code itself, run on
this machine with 1 or 2 threads, deviates from the vectors by up to 1.7 in a logit and 38 in
a residual. So the element-wise 1e-4 check is made stage by stage with the official pruning
choices (teacher forcing), and the plain end-to-end forward is checked with the tolerances
that survive the near-ties.
"""

import copy
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch

from bclfilter.geometry import symmetric_epipolar_distance, weighted_eight_point
from bclfilter.model import BCLNet, BCLNetConfig, from_official, graph_conv

OWN_VECTOR = Path(__file__).parent / "data" / "bclnet_regression_vector.pt"


def _sign_aligned_diff(e, e_ref):
    return min((e - e_ref).abs().max().item(), (e + e_ref).abs().max().item())


@pytest.fixture
def official_model(shared_reference):
    path = shared_reference / "official_layout_random_checkpoint.pth"
    if not path.exists():
        pytest.skip(f"{path} not present")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    # The literal formulation; the fast path is held to it in test_fast_path.py.
    model = BCLNet(BCLNetConfig(clusters=150), impl="reference")
    model.load_state_dict(from_official(model, ckpt["state_dict"]), strict=True)
    return model.eval()


def _teacher_forced(model, x, ref_logits):
    """Run the network stage by stage, making each pruning choice from the OFFICIAL logits.

    This isolates the layers from the discrete top-k decisions: a near-tie that the official
    float32 run broke one way and ours the other no longer changes which points later stages
    see, so every stage can be compared element-wise.
    """
    b, n, _ = x.shape
    _, w0, w1 = model.pruning_0(x.transpose(1, 2))
    n1 = n // 2
    w1_ref_kept, idx0 = torch.topk(ref_logits[1][None], n1, dim=1)
    x1 = torch.gather(x, 1, idx0.unsqueeze(-1).expand(b, n1, 4))
    weights = torch.relu(torch.tanh(torch.stack(
        [torch.gather(ref_logits[0][None], 1, idx0), w1_ref_kept], dim=-1)))
    feats, w0b, w1b = model.pruning_1(torch.cat([x1, weights], dim=-1).transpose(1, 2))
    n2 = n1 // 2
    idx1 = torch.topk(ref_logits[3][None], n2, dim=1)[1]
    x2 = torch.gather(x1, 1, idx1.unsqueeze(-1).expand(b, n2, 4))
    head = model.pruning_1.predict_head(
        torch.gather(feats, 2, idx1.unsqueeze(1).expand(b, feats.shape[1], n2)))
    w = torch.exp(head[:, 1]) * torch.sigmoid(head[:, 0])
    e_hat = weighted_eight_point(x2, w / (w.sum(dim=-1, keepdim=True) + 1e-5))
    return [w0[0], w1[0], w0b[0], w1b[0], head[0, 0]], e_hat[0]


@contextmanager
def _knn_graphs(replay=None):
    """Record every k-NN graph the reference graph convolutions compute (yields the list), or,
    given such a list, hand those graphs back in the same call order instead of searching."""
    computed = graph_conv.knn_indices
    graphs = [] if replay is None else list(replay)

    def patched(features, k):
        if replay is None:
            graphs.append(computed(features, k))
            return graphs[-1]
        idx = graphs.pop(0)
        assert idx.shape == (features.shape[0], features.shape[2], k)
        return idx

    graph_conv.knn_indices = patched
    try:
        yield graphs
    finally:
        graph_conv.knn_indices = computed


def _float64_graphs(model, x, ref_logits):
    """The k-NN graphs of the same teacher-forced network run in float64 (our own
    :func:`graph_conv.knn_indices`, exact to ~1e-15, so no float32 near-tie decides them)."""
    with _knn_graphs() as graphs:
        _teacher_forced(copy.deepcopy(model).double(), x.double(),
                        [t.double() for t in ref_logits])
    return graphs


@pytest.mark.parametrize("n", [1000, 2000])
def test_every_stage_matches_official_forward(official_model, shared_reference, n):
    """Element-wise, stage by stage, with the official pruning choices and the k-NN graphs of
    a float64 run of the same network.

    Why the graphs: the graph convolution groups a point's neighbours by rank, so the ORDER of
    near-equal neighbours matters, not only the set. On a 2-core AMD EPYC (AVX2 only) at
    N = 2000, float32 swaps two neighbours of point 800 (points 402 and 135, ranks 4 and 5) in
    module 1's first BCR graph, where float64 and the official run agree, and module 1's logits
    then differ by 4.1e-3; with the float64 graphs replayed, 3.5e-5 (all in float64: 6.1e-5).
    1 % weight noise in that graph convolution still reads 1.1e-3 to 4.4e-3 under the replay.
    ``python benchmarks/faithfulness_near_ties.py --reference ../shared/reference`` prints
    these figures. The graphs come from our own ``knn_indices`` on our own features, so a
    wrong k-NN or a wrong layer before it still shows here as a logit difference.
    """
    case = torch.load(shared_reference / "official_forward_vectors.pt",
                      weights_only=True)["cases"][n]
    x = case["x"][None]
    with torch.no_grad():
        graphs = _float64_graphs(official_model, x, case["logits"])
        with _knn_graphs(replay=graphs):
            logits, e_hat = _teacher_forced(official_model, x, case["logits"])
    # Module 0 sees the same input as the official run; its only k-NN near-tie (one point
    # at N = 2000 whose 9th and 10th neighbours are equidistant to float32 rounding, which
    # the official run broke the other way from float64) moves that point's logits by ~1e-3.
    # Everything else is within 1e-4.
    for ours, ref in zip(logits[:2], case["logits"][:2]):
        d = (ours - ref).abs()
        assert (d <= 1e-4).float().mean() >= 0.999
        # float32 rounding of the kernels: median 1.0014e-5 at N = 2000 on a 2-core AMD EPYC
        # (2026-12-20, the same code as on the Xeon where it was below 1e-5)
        assert d.median() <= 2e-5
    # Module 1 and the eight-point, element-wise.
    for ours, ref in zip(logits[2:], case["logits"][2:]):
        assert (ours - ref).abs().max() <= 1e-4
    assert _sign_aligned_diff(e_hat, case["e_hat"]) <= 1e-4
    # Full-size verification on the reference E_hat: float32 rounding only (the worst element
    # is 1e-4 relative on a residual of 2e-7; the median difference is 0).
    ref_res = symmetric_epipolar_distance(case["x"][None], case["e_hat"][None])[0]
    assert torch.allclose(ref_res, case["residuals"], rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("impl", ["reference", "fast"])
@pytest.mark.parametrize("n", [1000, 2000])
def test_end_to_end_matches_official_forward(official_model, shared_reference, n, impl):
    """The plain forward, with its own top-k and k-NN choices. Near-ties broken differently
    move a few points in and out of the kept sets or reorder a neighbourhood, so module 1 is
    compared as sorted sets and E_hat with the tolerance that survives it (measured: 2e-6 at
    N = 1000, 4e-5 to 2e-4 at N = 2000 depending on the CPU and thread count).

    The fast path rounds differently from the reference (folded BatchNorm, per-tap
    projections, chunked k-NN), so it meets more of the near-ties the other way. Measured on a
    2-core AMD EPYC (AVX2 only), 2026-12-21, share of module 1's sorted logits within 1e-3 /
    median difference, worst of its three outputs: reference 1.000 / 1.5e-5 at N = 2000,
    fast 0.970 / 2.1e-4. A wrong model: 1 % of a weight's std added as noise to module 1's
    first BCR graph convolution gives, on the fast path, 0.168 (N = 1000) and 0.732 (N = 2000)
    in its worst output; the same in module 0 gives 0.092 and 0.208
    (``benchmarks/faithfulness_near_ties.py``).
    """
    case = torch.load(shared_reference / "official_forward_vectors.pt",
                      weights_only=True)["cases"][n]
    with torch.no_grad():
        out = official_model.set_impl(impl)(case["x"][None])
    official_model.set_impl("reference")
    ours = [t[0] for t in out.logits]
    share, median = (0.98, 2e-4) if impl == "reference" else (0.95, 5e-4)
    for a, b in zip(ours[2:], case["logits"][2:]):
        d = (a.sort().values - b.sort().values).abs()
        assert (d <= 1e-3).float().mean() >= share
        assert d.median() <= median
    assert _sign_aligned_diff(out.E_hat[0], case["e_hat"]) <= (1e-4 if n == 1000 else 1e-3)
    rel = (out.residuals[0] - case["residuals"]).abs() / case["residuals"].clamp_min(1e-4)
    assert rel.median() <= 1e-3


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
