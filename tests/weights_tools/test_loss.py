"""weights_tools.loss: the classification and essential terms, stage labels, warm-up."""

import math

import pytest
import torch

from bclfilter.model import BCLNetOutput
from weights_tools.loss import BCLNetLoss, classification_loss, essential_loss, stage_labels


def _bce(z, y, pw=1.0):
    s = 1 / (1 + math.exp(-z))
    return -(pw * y * math.log(s) + (1 - y) * math.log(1 - s))


def test_classification_loss_hand_made_case():
    th = 1e-4
    logits = torch.tensor([[0.0, 1.0, -1.0, 2.0]], dtype=torch.float64)
    ys = torch.tensor([[0.0, 5e-5, 1e-3, 2e-4]], dtype=torch.float64)
    # positives: the first two; tau = exp(-|y - th| / th) = exp(-1), exp(-0.5); pos_weight 1.
    expected = (_bce(0.0 * math.exp(-1), 1) + _bce(1.0 * math.exp(-0.5), 1)
                + _bce(-1.0, 0) + _bce(2.0, 0)) / 4
    assert math.isclose(classification_loss(logits, ys, th).item(), expected, rel_tol=1e-12)


def test_pos_weight_balances_rare_positives():
    # 1 positive, 3 negatives -> pos_weight = 3 on the positive term.
    logits = torch.tensor([[0.5, 0.0, 0.0, 0.0]], dtype=torch.float64)
    ys = torch.tensor([[1e-4 * (1 - math.log(2)), 1.0, 1.0, 1.0]], dtype=torch.float64)
    tau = math.exp(-math.log(2))  # |y - th| / th = ln 2
    expected = (_bce(0.5 * tau, 1, pw=3.0) + 3 * _bce(0.0, 0)) / 4
    assert math.isclose(classification_loss(logits, ys).item(), expected, rel_tol=1e-12)


def test_no_positives_weight_is_one():
    logits = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    ys = torch.ones(1, 2, dtype=torch.float64)
    expected = (_bce(0.3, 0) + _bce(-0.2, 0)) / 2
    assert math.isclose(classification_loss(logits, ys).item(), expected, rel_tol=1e-12)


def _fake_output():
    n = 8
    kept0 = torch.tensor([[7, 6, 5, 4]])
    kept1 = torch.tensor([[7, 5]])
    logits = [torch.zeros(1, n), torch.zeros(1, n), torch.zeros(1, 4), torch.zeros(1, 4),
              torch.zeros(1, 2)]
    e = torch.tensor([[[0.0, 0, 0], [0, 0, -1], [0, 1, 0]]]) / math.sqrt(2)  # [t]x, t = x axis
    return BCLNetOutput(logits=logits, kept=[kept0, kept1], E_hat=e,
                        residuals=torch.zeros(1, n), scores=torch.ones(1, n),
                        eight_point_weights=torch.ones(1, 2) / 2)


def test_stage_labels_follow_kept_indices():
    ys = torch.arange(8.0)[None]
    labels = stage_labels(ys, _fake_output())
    assert torch.equal(labels[2], torch.tensor([[7.0, 6, 5, 4]]))
    assert torch.equal(labels[4], torch.tensor([[7.0, 5]]))


def test_essential_loss_zero_on_geometry_and_clamped():
    out = _fake_output()
    # pure x-translation: epipolar lines are horizontal, y1 == y2 is exact
    on = torch.tensor([[[0.1, 0.2, 0.5, 0.2], [-0.3, 0.4, 0.1, 0.4]]])
    assert essential_loss(out.E_hat, on).item() < 1e-12
    off = torch.tensor([[[0.0, 0.0, 0.0, 5.0]]])
    assert math.isclose(essential_loss(out.E_hat, off, margin=0.1).item(), 0.1, rel_tol=1e-6)


def test_essential_term_switches_on_after_warm_up():
    out = _fake_output()
    ys = torch.ones(1, 8)
    virt = torch.tensor([[[0.0, 0.0, 0.0, 5.0]]])
    loss_fn = BCLNetLoss(essential_start=10)
    before, parts = loss_fn(out, ys, virt, step=9)
    after, _ = loss_fn(out, ys, virt, step=10)
    assert math.isclose(after.item() - before.item(), 0.5 * parts["ess"], rel_tol=1e-6)
    assert BCLNetLoss.for_run(500_000).essential_start == 20_000
    assert BCLNetLoss.for_run(10_000).essential_start == 400


def test_distillation_is_smallest_where_the_student_agrees_with_the_teacher():
    from types import SimpleNamespace

    from weights_tools.loss import distillation_loss
    torch.manual_seed(0)
    t = [torch.randn(2, 50), torch.randn(2, 50)]
    teacher = SimpleNamespace(logits=t + [torch.randn(2, 25)])
    same = [v.clone().requires_grad_(True) for v in t]
    at_teacher = distillation_loss(SimpleNamespace(logits=same + [torch.zeros(2, 7)]), teacher)
    at_teacher.backward()
    assert all(v.grad.abs().max() < 1e-6 for v in same)   # its minimum
    moved = [v + 1.0 for v in t]
    assert distillation_loss(SimpleNamespace(logits=moved), teacher) > at_teacher + 0.05
    # only the first module's two maps count: changing the later ones changes nothing
    other = SimpleNamespace(logits=t + [torch.randn(2, 25) * 10])
    assert distillation_loss(other, teacher) == pytest.approx(float(at_teacher))
