import torch

from bclfilter.model.graph_conv import GroupedGraphConv, edge_features, knn_indices


def test_knn_matches_brute_force_and_self_first():
    g = torch.Generator().manual_seed(0)
    f = torch.randn(2, 5, 40, generator=g, dtype=torch.float64)
    idx = knn_indices(f, 6)
    d = torch.cdist(f.transpose(1, 2), f.transpose(1, 2))
    ref = d.argsort(dim=-1)[..., :6]
    assert torch.equal(idx, ref)
    assert torch.equal(idx[..., 0], torch.arange(40).expand(2, 40))


def test_edge_features_layout():
    f = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)
    idx = torch.tensor([[[0, 2], [1, 3], [2, 0], [3, 1]]] * 2)
    e = edge_features(f, idx)
    assert e.shape == (2, 6, 4, 2)
    # point 1 of batch 0, neighbour slot 1 is point 3: [f_1, f_1 - f_3]
    assert torch.equal(e[0, :, 1, 1], torch.cat([f[0, :, 1], f[0, :, 1] - f[0, :, 3]]))


def test_grouped_graph_conv_groups_in_distance_order():
    # With k = 6 and 2 groups, the first group-conv tap sees neighbours 0-2, the second 3-5.
    torch.manual_seed(0)
    conv = GroupedGraphConv(4, 6, 2).eval()
    assert conv.group_conv.weight.shape == (4, 8, 1, 3)
    assert conv.aggregate_conv.weight.shape == (4, 4, 1, 2)
    x = torch.randn(1, 4, 20)
    out = conv(x)
    assert out.shape == (1, 4, 20) and (out >= 0).all()
    idx = knn_indices(x, 6)
    e = edge_features(x, idx)
    manual = torch.relu(conv.group_bn(conv.group_conv(e)))
    manual = torch.relu(conv.aggregate_bn(conv.aggregate_conv(manual))).squeeze(3)
    assert torch.allclose(out, manual, atol=1e-5, rtol=1e-5)
