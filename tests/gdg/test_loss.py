from __future__ import annotations

import pytest
import torch

from gspr.gdg.loss import lazy_triplet_loss, tuple_loss


def test_hand_computed_values():
    q = torch.tensor([0.0, 0.0])
    pos = torch.tensor([[1.0, 0.0], [0.0, 0.5]])  # squared distances 1.0 and 0.25: hardest = 1.0
    neg = torch.tensor([[2.0, 0.0], [1.0, 0.0], [0.0, 1.2]])  # 4.0, 1.0, 1.44
    # hinges: [0.5 + 1 - 4]+ = 0, [0.5 + 1 - 1]+ = 0.5, [0.5 + 1 - 1.44]+ = 0.06 -> max 0.5
    assert lazy_triplet_loss(q, pos, neg).item() == pytest.approx(0.5)
    assert lazy_triplet_loss(q, pos, neg, margin=0.1).item() == pytest.approx(0.1)
    close = torch.tensor([[0.0, 0.8]])  # 0.64: [0.5 + 0.25 - 0.64]+ = 0.11
    assert lazy_triplet_loss(q, pos[1:], close).item() == pytest.approx(0.11, abs=1e-6)
    assert lazy_triplet_loss(q, pos[1:], neg[:1]).item() == 0.0


def test_best_positive_variant():
    q = torch.tensor([0.0, 0.0])
    pos = torch.tensor([[1.0, 0.0], [0.0, 0.5]])  # squared distances 1.0 and 0.25: best = 0.25
    neg = torch.tensor([[2.0, 0.0], [1.0, 0.0], [0.0, 1.2]])  # 4.0, 1.0, 1.44
    # hinges: [0.5 + 0.25 - 4]+ = 0, [0.5 + 0.25 - 1]+ = 0, [0.5 + 0.25 - 1.44]+ = 0 -> 0
    assert lazy_triplet_loss(q, pos, neg, positive="best").item() == 0.0
    # margin 1: [1 + 0.25 - 1]+ = 0.25 is the largest hinge
    assert lazy_triplet_loss(q, pos, neg, margin=1.0, positive="best").item() == pytest.approx(0.25)
    with pytest.raises(ValueError, match="positive"):
        lazy_triplet_loss(q, pos, neg, positive="random")


def test_tuple_layout_and_gradient():
    d = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.5], [2.0, 0.0], [1.0, 0.0], [0.0, 1.2]], requires_grad=True)
    loss = tuple_loss(d, positives=2)
    assert loss.item() == pytest.approx(0.5)
    loss.backward()
    # only the hardest positive (row 1) and the violating negative (row 4) receive a gradient
    assert d.grad[[2, 3, 5]].abs().sum() == 0 and d.grad[1].abs().sum() > 0 and d.grad[4].abs().sum() > 0


def test_bad_shapes():
    with pytest.raises(ValueError, match="positives"):
        lazy_triplet_loss(torch.zeros(4), torch.zeros(0, 4), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="query"):
        lazy_triplet_loss(torch.zeros(1, 4), torch.zeros(2, 4), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="descriptors"):
        tuple_loss(torch.zeros(3, 4), positives=2)
