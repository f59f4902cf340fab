"""Lazy triplet loss as GSPR trains with it (METHOD.md 1.5): squared L2 distances, the hardest (farthest)
positive, and the largest hinge over the negatives."""

from __future__ import annotations

import torch

#: the paper's margin m.
DEFAULT_MARGIN = 0.5


def lazy_triplet_loss(
    query: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, margin: float = DEFAULT_MARGIN
) -> torch.Tensor:
    """max_j [m + max_i |q - p_i|^2 - |q - n_j|^2]_+ for query (D,), positives (P, D), negatives (Q, D)."""
    if query.ndim != 1:
        raise ValueError(f"query: expected (D,), got {tuple(query.shape)}")
    for name, t in (("positives", positives), ("negatives", negatives)):
        if t.ndim != 2 or t.shape[0] == 0 or t.shape[1] != query.shape[0]:
            raise ValueError(f"{name}: expected (K >= 1, {query.shape[0]}), got {tuple(t.shape)}")
    hardest_positive = ((positives - query) ** 2).sum(dim=1).max()
    negative = ((negatives - query) ** 2).sum(dim=1)
    return torch.clamp(margin + hardest_positive - negative, min=0.0).max()


def tuple_loss(descriptors: torch.Tensor, positives: int, margin: float = DEFAULT_MARGIN) -> torch.Tensor:
    """Loss of one training tuple laid out as [query, positives..., negatives...] (GSPR's batch order)."""
    if descriptors.ndim != 2 or descriptors.shape[0] < positives + 2:
        raise ValueError(f"descriptors: expected (1 + {positives} + negatives, D), got {tuple(descriptors.shape)}")
    return lazy_triplet_loss(descriptors[0], descriptors[1 : 1 + positives], descriptors[1 + positives :], margin)
