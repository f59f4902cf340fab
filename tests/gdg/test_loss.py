from __future__ import annotations

import math

import pytest
import torch

from gspr.gdg.loss import info_nce_loss, lazy_triplet_loss, tuple_loss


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


def test_info_nce_hand_computed():
    q = torch.tensor([0.0, 0.0])
    pos = torch.tensor([[1.0, 0.0], [0.0, 0.5]])  # squared distances 1.0 and 0.25
    neg = torch.tensor([[2.0, 0.0], [1.0, 0.0]])  # 4.0 and 1.0
    # hardest positive 1.0, t = 0.5: logits -2, -8, -2 -> log(e^-2 + e^-8 + e^-2) + 2
    expected = math.log(2 * math.exp(-2) + math.exp(-8)) + 2
    assert info_nce_loss(q, pos, neg, temperature=0.5).item() == pytest.approx(expected, rel=1e-6)
    # best positive 0.25: logits -0.5, -8, -2
    best = math.log(math.exp(-0.5) + math.exp(-8) + math.exp(-2)) + 0.5
    assert info_nce_loss(q, pos, neg, temperature=0.5, positive="best").item() == pytest.approx(best, rel=1e-6)
    with pytest.raises(ValueError, match="temperature"):
        info_nce_loss(q, pos, neg, temperature=0.0)


def test_collapse_is_the_triplet_optimum_but_not_the_info_nce_one():
    """Real fine-tuning collapsed (docs/results/real-tune). Over tuples whose positive is nearer than the
    negatives on average but not nearer than the nearest of six, the lazy triplet's mean is lowest with every
    descriptor shrunk to one point (the margin); InfoNCE's is log 7 there and lower at a finite scale, which
    grows with the temperature (why round 9 of recipes/real_lidar.py dropped a temperature of 0.03)."""
    g = torch.Generator().manual_seed(0)

    def tuple_at(radius: torch.Tensor) -> torch.Tensor:
        direction = torch.nn.functional.normalize(torch.randn(radius.numel(), 8, generator=g), dim=1)
        return torch.cat([torch.zeros(1, 8), direction * radius[:, None]])

    tuples = [tuple_at(torch.cat([0.8 + 0.1 * torch.randn(1, generator=g), 1.0 + 0.3 * torch.randn(6, generator=g)]))
              for _ in range(200)]
    scales = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0)

    def mean(scale: float, loss: str, temperature: float = 0.1) -> float:
        return float(torch.stack([tuple_loss(t * scale, positives=1, loss=loss, temperature=temperature)
                                  for t in tuples]).mean())

    assert mean(1e-3, "triplet") == pytest.approx(0.5, abs=1e-4)
    assert all(mean(s, "triplet") > 0.5 for s in scales)
    best = {}
    for temperature in (0.03, 0.1, 1.0):
        assert mean(1e-3, "infonce", temperature) == pytest.approx(math.log(7), abs=1e-3)
        losses = [mean(s, "infonce", temperature) for s in scales]
        assert min(losses) < math.log(7) - 0.15
        best[temperature] = scales[losses.index(min(losses))]
    assert best[0.03] < best[0.1] < best[1.0]
    with pytest.raises(ValueError, match="loss"):
        tuple_loss(tuples[0], positives=1, loss="contrastive")
