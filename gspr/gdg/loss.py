"""Lazy triplet loss as GSPR trains with it: squared L2 distances, the hardest (farthest)
positive, and the largest hinge over the negatives. ``positive="best"`` takes the nearest positive instead,
as PointNetVLAD does."""

from __future__ import annotations

from typing import Literal

import torch

PositiveChoice = Literal["hardest", "best"]

#: the paper's margin m.
DEFAULT_MARGIN = 0.5


def lazy_triplet_loss(
    query: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, margin: float = DEFAULT_MARGIN,
    positive: PositiveChoice = "hardest",
) -> torch.Tensor:
    """max_j [m + max_i |q - p_i|^2 - |q - n_j|^2]_+ for query (D,), positives (P, D), negatives (Q, D);
    with ``positive="best"`` the min over i replaces the max."""
    if query.ndim != 1:
        raise ValueError(f"query: expected (D,), got {tuple(query.shape)}")
    for name, t in (("positives", positives), ("negatives", negatives)):
        if t.ndim != 2 or t.shape[0] == 0 or t.shape[1] != query.shape[0]:
            raise ValueError(f"{name}: expected (K >= 1, {query.shape[0]}), got {tuple(t.shape)}")
    if positive not in ("hardest", "best"):
        raise ValueError(f"positive: expected 'hardest' or 'best', got {positive!r}")
    d_pos = ((positives - query) ** 2).sum(dim=1)
    chosen = d_pos.max() if positive == "hardest" else d_pos.min()
    negative = ((negatives - query) ** 2).sum(dim=1)
    return torch.clamp(margin + chosen - negative, min=0.0).max()


def tuple_loss(descriptors: torch.Tensor, positives: int, margin: float = DEFAULT_MARGIN,
               positive: PositiveChoice = "hardest") -> torch.Tensor:
    """Loss of one training tuple laid out as [query, positives..., negatives...] (GSPR's batch order)."""
    if descriptors.ndim != 2 or descriptors.shape[0] < positives + 2:
        raise ValueError(f"descriptors: expected (1 + {positives} + negatives, D), got {tuple(descriptors.shape)}")
    return lazy_triplet_loss(descriptors[0], descriptors[1 : 1 + positives], descriptors[1 + positives :], margin,
                             positive)
