"""NetVLAD aggregation with a projection and context gating (PointNetVLAD's "Loupe"), as GSPR configures it:
no batch norm anywhere, biases on the assignment and the gate instead (as GSPR's code has it)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class ContextGating(nn.Module):
    """v * sigmoid(v G + g)."""

    def __init__(self, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(dim, dim) / math.sqrt(dim))
        self.bias = nn.Parameter(torch.randn(dim) / math.sqrt(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(x @ self.weight + self.bias)


class NetVLAD(nn.Module):
    """(B, N, D) local features -> (B, out_dim) global vector (not yet L2-normalised).

    a = softmax(x W + b) over K clusters; V_k = sum_n a_nk x_n - (sum_n a_nk) c_k; each V_k is L2-normalised,
    the (D x K) matrix flattened and L2-normalised, projected by H (D K x out_dim), then context-gated."""

    def __init__(self, feature_dim: int, clusters: int, out_dim: int, gating: bool = True):
        super().__init__()
        self.feature_dim, self.clusters = feature_dim, clusters
        scale = 1.0 / math.sqrt(feature_dim)  # PointNetVLAD's initialisation for all of these
        self.assign_weight = nn.Parameter(torch.randn(feature_dim, clusters) * scale)
        self.assign_bias = nn.Parameter(torch.randn(clusters) * scale)
        self.centroids = nn.Parameter(torch.randn(feature_dim, clusters) * scale)
        self.projection = nn.Parameter(torch.randn(feature_dim * clusters, out_dim) * scale)
        self.gating = ContextGating(out_dim) if gating else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 3 or x.shape[-1] != self.feature_dim:
            raise ValueError(f"x: expected (B, N, {self.feature_dim}), got {tuple(x.shape)}")
        assign = torch.softmax(x @ self.assign_weight + self.assign_bias, dim=-1)  # (B, N, K)
        vlad = x.transpose(1, 2) @ assign - assign.sum(dim=1, keepdim=True) * self.centroids  # (B, D, K)
        vlad = F.normalize(vlad, dim=1)
        vlad = F.normalize(vlad.reshape(x.shape[0], -1), dim=1)
        out = vlad @ self.projection
        return self.gating(out) if self.gating is not None else out
