"""Training losses over one tuple [query, positives..., negatives...].

``triplet`` is the lazy triplet loss GSPR trains with: squared L2 distances, the hardest (farthest) positive, and
the largest hinge over the negatives (``positive="best"`` takes the nearest positive instead, as PointNetVLAD
does). Its minimum over a collapsed embedding (every descriptor equal) is the margin, so when a tuple's positive
starts farther than its negatives, shrinking every distance is a way down, and real fine-tuning took it
(docs/results/real-tune). ``infonce`` is a softmax over the negatives with the positive, on logits
-|q - x|^2 / temperature: a collapsed embedding costs log(1 + negatives), what knowing nothing costs, and an
embedding that ranks positives ahead on average costs less at some finite scale (squared distances of the order
of the temperature), so training does not end collapsed."""

from __future__ import annotations

import math
from typing import Literal

import torch

PositiveChoice = Literal["hardest", "best"]
LossName = Literal["triplet", "infonce"]
LOSSES = ("triplet", "infonce")

#: the paper's margin m.
DEFAULT_MARGIN = 0.5
#: InfoNCE temperature on squared distances. For unit descriptors -d^2 / t = (2 cos - 2) / t, so 0.1 here is a
#: cosine temperature of 0.05.
DEFAULT_TEMPERATURE = 0.1


def _check(query: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, positive: str) -> None:
    if query.ndim != 1:
        raise ValueError(f"query: expected (D,), got {tuple(query.shape)}")
    for name, t in (("positives", positives), ("negatives", negatives)):
        if t.ndim != 2 or t.shape[0] == 0 or t.shape[1] != query.shape[0]:
            raise ValueError(f"{name}: expected (K >= 1, {query.shape[0]}), got {tuple(t.shape)}")
    if positive not in ("hardest", "best"):
        raise ValueError(f"positive: expected 'hardest' or 'best', got {positive!r}")


def _chosen_positive(query: torch.Tensor, positives: torch.Tensor, positive: str) -> torch.Tensor:
    d_pos = ((positives - query) ** 2).sum(dim=1)
    return d_pos.max() if positive == "hardest" else d_pos.min()


def lazy_triplet_loss(
    query: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, margin: float = DEFAULT_MARGIN,
    positive: PositiveChoice = "hardest",
) -> torch.Tensor:
    """max_j [m + max_i |q - p_i|^2 - |q - n_j|^2]_+ for query (D,), positives (P, D), negatives (Q, D);
    with ``positive="best"`` the min over i replaces the max."""
    _check(query, positives, negatives, positive)
    chosen = _chosen_positive(query, positives, positive)
    negative = ((negatives - query) ** 2).sum(dim=1)
    return torch.clamp(margin + chosen - negative, min=0.0).max()


def info_nce_loss(
    query: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor,
    temperature: float = DEFAULT_TEMPERATURE, positive: PositiveChoice = "hardest",
) -> torch.Tensor:
    """-log softmax of the chosen positive among it and the negatives, logits -|q - x|^2 / t. Equal distances
    give log(1 + Q); the positive (hardest or best, as in the triplet) is the one pulled in."""
    _check(query, positives, negatives, positive)
    if not (temperature > 0 and math.isfinite(temperature)):
        raise ValueError(f"temperature: expected a positive number, got {temperature}")
    chosen = _chosen_positive(query, positives, positive)
    negative = ((negatives - query) ** 2).sum(dim=1)
    logits = -torch.cat([chosen.reshape(1), negative]) / temperature
    return torch.logsumexp(logits, dim=0) - logits[0]


def tuple_loss(descriptors: torch.Tensor, positives: int, margin: float = DEFAULT_MARGIN,
               positive: PositiveChoice = "hardest", loss: LossName = "triplet",
               temperature: float = DEFAULT_TEMPERATURE) -> torch.Tensor:
    """Loss of one training tuple laid out as [query, positives..., negatives...] (GSPR's batch order)."""
    if descriptors.ndim != 2 or descriptors.shape[0] < positives + 2:
        raise ValueError(f"descriptors: expected (1 + {positives} + negatives, D), got {tuple(descriptors.shape)}")
    q, pos, neg = descriptors[0], descriptors[1 : 1 + positives], descriptors[1 + positives :]
    if loss == "triplet":
        return lazy_triplet_loss(q, pos, neg, margin, positive)
    if loss == "infonce":
        return info_nce_loss(q, pos, neg, temperature, positive)
    raise ValueError(f"loss: expected one of {LOSSES}, got {loss!r}")
