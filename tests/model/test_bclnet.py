import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig
from tests.helpers import random_correspondences


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return BCLNet(BCLNetConfig()).eval()


def test_parameter_count_matches_the_paper_model(model):
    assert sum(p.numel() for p in model.parameters()) == 4_872_694
    assert len(model.state_dict()) == 1160


@pytest.mark.parametrize("b,n", [(1, 32), (2, 100), (3, 257)])
def test_output_shapes(model, b, n):
    with torch.no_grad():
        out = model(random_correspondences(b, n))
    n1, n2 = n // 2, (n // 2) // 2
    assert [t.shape for t in out.logits] == [(b, n), (b, n), (b, n1), (b, n1), (b, n2)]
    assert [t.shape for t in out.kept] == [(b, n1), (b, n2)]
    assert out.E_hat.shape == (b, 3, 3)
    assert out.residuals.shape == (b, n) and out.scores.shape == (b, n)
    assert torch.allclose(out.E_hat.flatten(1).norm(dim=1), torch.ones(b))
    assert ((out.scores >= 0) & (out.scores <= 1)).all()
    assert torch.equal(out.inliers, out.residuals < model.config.inlier_threshold)
    # kept[1] is a subset of kept[0], both index the input.
    for i in range(b):
        assert set(out.kept[1][i].tolist()) <= set(out.kept[0][i].tolist())
        assert len(set(out.kept[0][i].tolist())) == n1


def test_min_kept_floor_sets_the_kept_sizes_and_keeps_the_top_scores(model):
    """A min_kept floor changes only how many points each module keeps: the same weights,
    module 0's top-N1 of the same w1 (its N1 = 60 first ones are the plain model's 50 and 10
    more), and the eight-point on N2 = 60 points."""
    floored = BCLNet(BCLNetConfig(min_kept=60)).eval()
    floored.load_state_dict(model.state_dict())
    x = random_correspondences(2, 100, seed=5)
    with torch.no_grad():
        a, b = model(x), floored(x)
    assert [t.shape[1] for t in b.kept] == [60, 60] and b.eight_point_weights.shape == (2, 60)
    assert torch.equal(a.logits[1], b.logits[1])          # module 0 sees the same input
    assert torch.equal(b.kept[0][:, :50], a.kept[0])
    assert torch.allclose(b.eight_point_weights.sum(-1), torch.ones(2), atol=1e-4)


def test_min_kept_floor_changes_nothing_from_four_times_the_floor(model):
    """N >= 4 * min_kept: both modules keep floor(n / 2) anyway, so the forward is the plain
    one, output for output (what lets a floor ship without re-measuring N = 2000 suites)."""
    floored = BCLNet(BCLNetConfig(min_kept=64)).eval()
    floored.load_state_dict(model.state_dict())
    x = random_correspondences(1, 256, seed=6)
    with torch.no_grad():
        a, b = model(x), floored(x)
    assert all(torch.equal(u, v) for u, v in zip(a.kept, b.kept))
    assert torch.equal(a.E_hat, b.E_hat) and torch.equal(a.scores, b.scores)


def test_kept_points_are_the_top_w1(model):
    with torch.no_grad():
        out = model(random_correspondences(1, 80))
    w1 = out.logits[1][0]
    kept = out.kept[0][0]
    assert w1[kept].min() >= w1[~torch.isin(torch.arange(80), kept)].max()
    assert (w1[kept][1:] <= w1[kept][:-1]).all()  # highest first


def test_score_mapping(model):
    with torch.no_grad():
        out = model(random_correspondences(1, 64))
    th = model.config.inlier_threshold
    assert torch.allclose(out.scores, th / (th + out.residuals))


def test_permutation_equivariance(model):
    m = model.double()
    try:
        x = random_correspondences(2, 96, seed=3, dtype=torch.float64)
        perm = torch.randperm(96, generator=torch.Generator().manual_seed(1))
        with torch.no_grad():
            a, b = m(x), m(x[:, perm])
        for i in (0, 1):
            assert torch.allclose(a.logits[i][:, perm], b.logits[i], atol=1e-9)
        assert torch.allclose(a.residuals[:, perm], b.residuals, rtol=1e-7, atol=1e-12)
        assert torch.allclose(a.scores[:, perm], b.scores, atol=1e-9)
        sign = torch.sign((a.E_hat * b.E_hat).sum(dim=(1, 2))).view(-1, 1, 1)
        assert torch.allclose(a.E_hat, sign * b.E_hat, atol=1e-9)
        # The same input points are kept, in the same order: b.kept indexes the permuted input.
        for j in (0, 1):
            assert torch.equal(perm[b.kept[j]], a.kept[j])
        for j in (2, 3, 4):
            assert torch.allclose(a.logits[j], b.logits[j], atol=1e-9)
    finally:
        model.float()


@pytest.mark.parametrize("n", [0, 8, 31])
def test_too_few_correspondences_is_a_clear_error(model, n):
    with pytest.raises(ValueError, match=r"at least 32 correspondences.*N=%d" % n):
        model(random_correspondences(1, n) if n else torch.zeros(1, 0, 4))


def test_bad_shape(model):
    with pytest.raises(ValueError, match=r"\(B, N, 4\)"):
        model(torch.zeros(10, 4))


def test_train_mode_is_differentiable():
    torch.manual_seed(0)
    m = BCLNet(BCLNetConfig(clusters=8)).train()
    out = m(random_correspondences(2, 64))
    loss = sum(t.sum() for t in out.logits) + out.E_hat.abs().sum()
    loss.backward()
    grads = {name: p.grad for name, p in m.named_parameters()}
    head = [g for name, g in grads.items() if "pruning_1.head" in name and "shortcut" not in name]
    assert head and all(g is not None and torch.isfinite(g).all() for g in head)
    # The stem of module 0 gets gradient too: the loss reaches the first layer.
    assert grads["pruning_0.stem.conv.weight"].abs().sum() > 0
    # Shortcuts of identity ResNet blocks are kept only for checkpoint compatibility.
    assert grads["pruning_0.encoder.0.shortcut.weight"] is None


def test_irls_steps_re_solve_the_networks_eight_point():
    """With ``irls_steps`` the forward's E_hat is the reweighted eight-point on the kept points
    with the network's weights, and the verification follows it; the logits do not change."""
    from bclfilter.geometry import reweighted_eight_point, symmetric_epipolar_distance

    torch.manual_seed(0)
    plain = BCLNet(BCLNetConfig(eight_point="conditioned")).eval()
    cfg = BCLNetConfig(eight_point="conditioned", irls_steps=3, irls_final_threshold=1e-6)
    irls = BCLNet(cfg).eval()
    irls.load_state_dict(plain.state_dict())
    x = random_correspondences(2, 200, seed=4)
    with torch.no_grad():
        a, b = plain(x), irls(x)
    for la, lb in zip(a.logits, b.logits):
        assert torch.equal(la, lb)
    xk = torch.gather(x, 1, b.kept[1].unsqueeze(-1).expand(-1, -1, 4))
    E = reweighted_eight_point(xk, b.eight_point_weights, cfg.irls_thresholds, conditioned=True)
    assert torch.allclose(b.E_hat, E, atol=1e-6)
    assert not torch.allclose(a.E_hat.abs(), b.E_hat.abs(), atol=1e-3)
    assert torch.allclose(b.residuals, symmetric_epipolar_distance(x, b.E_hat), rtol=1e-5)


def test_guide_scores_are_the_first_solves_verification():
    """Without re-solves ``guide_scores`` is ``scores``; with them it stays the verification
    under the single (paper's) solve, which the default path's estimators rank by."""
    torch.manual_seed(0)
    plain = BCLNet(BCLNetConfig(eight_point="conditioned")).eval()
    irls = BCLNet(BCLNetConfig(eight_point="conditioned", irls_steps=4)).eval()
    irls.load_state_dict(plain.state_dict())
    x = random_correspondences(1, 300, seed=6)
    with torch.no_grad():
        a, b = plain(x), irls(x)
    assert a.guide_scores is a.scores
    assert torch.equal(b.guide_scores, a.scores)
    assert not torch.allclose(b.scores, a.scores, atol=1e-3)


def _graph_searches(model, x, monkeypatch):
    """How many k-NN searches one forward of ``model`` runs."""
    import bclfilter.model.graph_conv as gc
    import bclfilter.model.pruning_module as pm
    calls = []
    real = gc.knn_graph

    def counting(features, k):
        calls.append((tuple(features.shape), k))
        return real(features, k)
    monkeypatch.setattr(gc, "knn_graph", counting)
    monkeypatch.setattr(pm, "knn_graph", counting)
    with torch.no_grad():
        out = model(x)
    return calls, out


def test_shared_graph_searches_once_per_pruning_module(monkeypatch):
    torch.manual_seed(0)
    x = torch.randn(1, 200, 4)
    per_conv = BCLNet(BCLNetConfig(channels=16, clusters=8)).eval()
    shared = BCLNet(BCLNetConfig(channels=16, clusters=8, graph="shared")).eval()
    shared.load_state_dict(per_conv.state_dict())   # no parameters of its own
    calls, _ = _graph_searches(per_conv, x, monkeypatch)
    assert len(calls) == 16
    calls, out = _graph_searches(shared, x, monkeypatch)
    # one search per module: module 0 on all 200 points (k 9), module 1 on the kept 100 (k 6)
    assert calls == [((1, 16, 200), 9), ((1, 16, 100), 6)]
    assert out.E_hat.shape == (1, 3, 3) and torch.isfinite(out.scores).all()


def test_shared_graph_is_the_encoders_graph_in_every_convolution(monkeypatch):
    """Each graph convolution of a shared-graph module sees the k-NN graph of the module's
    encoder output, and the reference implementation gives the same forward."""
    from bclfilter.model.graph_conv import GroupedGraphConv, knn_indices
    torch.manual_seed(1)
    x = torch.randn(1, 150, 4)
    model = BCLNet(BCLNetConfig(channels=16, clusters=8, graph="shared")).eval()
    seen = []
    original = GroupedGraphConv.forward

    def spy(self, feats, idx=None):
        seen.append(idx)
        return original(self, feats, idx)
    monkeypatch.setattr(GroupedGraphConv, "forward", spy)
    with torch.no_grad():
        enc = model.pruning_0.encoder(model.pruning_0.stem(x.transpose(1, 2)))
        fast = model(x)
        expected = knn_indices(enc, 9)
        assert len(seen) == 16 and all(i is not None for i in seen)
        assert all(torch.equal(i, seen[0]) for i in seen[:8])
        assert torch.equal(seen[0], expected)
        ref = model.set_impl("reference")(x)
    for a, b in zip(fast.logits, ref.logits):   # the per-conv model agrees to 7e-4 here
        assert torch.allclose(a, b, atol=1e-3)
    assert all(torch.equal(a, b) for a, b in zip(fast.kept, ref.kept))


def test_graph_setting_is_checked():
    with pytest.raises(ValueError, match="graph must be one of"):
        BCLNetConfig(graph="coords")
