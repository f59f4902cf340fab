"""3D-GCN building blocks, written from the formulation, with a memory-lean kernel.

A graph convolution maps features X (B, N, Cin) over a kNN graph to (B, N, Cout):

    F = X W + b,  centre = F[..., :Cout],  support = F[..., Cout:]            (S support slots per channel)
    theta[n, j, s, c] = ReLU(u[n, j] . normalize(D)[:, s, c]),  u = unit direction from point n to neighbour j
    out[n, c] = centre[n, c] + sum_s max_j theta[n, j, s, c] * support[idx[n, j], s, c]

The reference formulation materialises (B, N, J, S*Cout) products and lets autograd keep them for backward.
``neighbour_max`` computes the same values chunk by chunk and keeps only the arg-max neighbour of each output
for its hand-written backward, which is what makes a 9-cloud training tuple fit and run on a CPU.

Since u only enters through dot products with D, rotating the cloud by R is the same as rotating every
direction parameter by R^T: the layer is rotation-equivariant in its parameters, not invariant. It is exactly
invariant to translation and to uniform scaling of the vertices, and the kNN graph is invariant to all three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from gspr.gdg.knn import knn


@dataclass(frozen=True)
class Graph:
    """A cloud's kNN graph: neighbour indices and unit directions towards them (no gradient)."""

    index: torch.Tensor  # (B, N, J) int64
    directions: torch.Tensor  # (B, N, J, 3), zero where a neighbour coincides with the point

    @staticmethod
    def build(vertices: torch.Tensor, neighbours: int, workers: int = 1) -> "Graph":
        index = knn(vertices, neighbours, workers).to(vertices.device)
        v = vertices.detach()
        return Graph(index=index, directions=F.normalize(gather_rows(v, index) - v.unsqueeze(2), dim=-1))


def gather_rows(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, N, C), index (B, M, K) -> (B, M, K, C) with out[b, m, k] = values[b, index[b, m, k]]."""
    b, n, c = values.shape
    offset = (torch.arange(b, device=index.device) * n).view(b, *([1] * (index.ndim - 1)))
    flat = (index + offset).reshape(-1)
    return values.reshape(b * n, c).index_select(0, flat).view(*index.shape, c)


def neighbour_max_reference(
    support: torch.Tensor, dirs: torch.Tensor, directions: torch.Tensor, index: torch.Tensor
) -> torch.Tensor:
    """max_j ReLU(u_j . d_c) * support[idx_j, c] with every intermediate materialised (the slow reference).

    support (B, N, C), dirs (3, C) unit columns, directions (B, N, J, 3), index (B, N, J) -> (B, N, C)."""
    theta = torch.relu(directions @ dirs)
    return (theta * gather_rows(support, index)).max(dim=2).values


class _NeighbourMax(torch.autograd.Function):
    """Chunked forward of :func:`neighbour_max_reference` that saves only the arg-max neighbour.

    The batch is flattened to B*N rows so each chunk writes contiguous output, and the chunk's two work
    buffers (directions x kernel, gathered support) are allocated once and reused, sized to stay in cache."""

    @staticmethod
    def forward(ctx, support, dirs, directions, index, chunk_elements):  # type: ignore[override]
        b, n, j = index.shape
        c = support.shape[-1]
        flat = support.reshape(b * n, c)
        idx = (index + (torch.arange(b, device=index.device) * n).view(b, 1, 1)).reshape(b * n, j)
        u = directions.reshape(b * n, j, 3)
        out = support.new_empty((b * n, c))
        arg = torch.empty((b * n, c), dtype=torch.long, device=support.device)
        rows = max(1, chunk_elements // (j * c))
        theta_buf, gather_buf = support.new_empty((rows * j, c)), support.new_empty((rows * j, c))
        for start in range(0, b * n, rows):
            stop = min(start + rows, b * n)
            m = stop - start
            theta = torch.mm(u[start:stop].reshape(-1, 3), dirs, out=theta_buf[: m * j]).relu_()
            theta.mul_(torch.index_select(flat, 0, idx[start:stop].reshape(-1), out=gather_buf[: m * j]))
            torch.max(theta.view(m, j, c), dim=1, out=(out[start:stop], arg[start:stop]))
        ctx.save_for_backward(flat, dirs, u, idx, arg)
        ctx.shape = (b, n, c)
        return out.view(b, n, c)

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        flat, dirs, u, idx, arg = ctx.saved_tensors
        grad = grad.reshape(flat.shape)
        rows, c = arg.shape
        neighbour = torch.gather(idx, 1, arg)  # (B*N, C): which row won each output
        u_won = torch.gather(u, 1, arg.unsqueeze(-1).expand(rows, c, 3))  # (B*N, C, 3)
        pre = (u_won * dirs.t()).sum(-1)
        grad_support = grad_dirs = None
        if ctx.needs_input_grad[0]:
            grad_support = torch.zeros_like(flat).scatter_add_(0, neighbour, grad * torch.relu(pre)).view(ctx.shape)
        if ctx.needs_input_grad[1]:
            won = torch.gather(flat, 0, neighbour)
            grad_dirs = torch.einsum("nc,nck->kc", grad * won * (pre > 0), u_won)
        return grad_support, grad_dirs, None, None, None


def neighbour_max(
    support: torch.Tensor,
    dirs: torch.Tensor,
    directions: torch.Tensor,
    index: torch.Tensor,
    chunk_elements: int = 1 << 18,
) -> torch.Tensor:
    """Same values and gradients as :func:`neighbour_max_reference`, memory O(B N C) instead of O(B N J C)."""
    return _NeighbourMax.apply(support.contiguous(), dirs.contiguous(), directions.contiguous(), index, chunk_elements)


class GraphConv(nn.Module):
    """3D-GCN ``Conv_layer(Cin, Cout, S)``: no BN and no activation inside (the caller applies ReLU)."""

    def __init__(
        self, in_channels: int, out_channels: int, support: int = 1, fused: bool = True, chunk_elements: int = 1 << 18
    ):
        super().__init__()
        self.in_channels, self.out_channels, self.support = in_channels, out_channels, support
        self.fused, self.chunk_elements = fused, chunk_elements
        self.weight = nn.Parameter(torch.empty(in_channels, (support + 1) * out_channels))
        self.bias = nn.Parameter(torch.empty((support + 1) * out_channels))
        self.directions = nn.Parameter(torch.empty(3, support * out_channels))
        bound = 1.0 / math.sqrt(out_channels * (support + 1))  # 3D-GCN's uniform initialisation
        for p in (self.weight, self.bias, self.directions):
            nn.init.uniform_(p, -bound, bound)

    def forward(self, features: torch.Tensor, graph: Graph) -> torch.Tensor:
        if features.shape[-1] != self.in_channels:
            raise ValueError(f"features: expected {self.in_channels} channels, got {features.shape[-1]}")
        out = features @ self.weight + self.bias
        centre, support = out[..., : self.out_channels], out[..., self.out_channels :]
        dirs = F.normalize(self.directions, dim=0)
        if self.fused:
            response = neighbour_max(support, dirs, graph.directions, graph.index, self.chunk_elements)
        else:
            response = neighbour_max_reference(support, dirs, graph.directions, graph.index)
        b, n, _ = response.shape
        return centre + response.view(b, n, self.support, self.out_channels).sum(dim=2)


def max_pool(features: torch.Tensor, index: torch.Tensor, keep: torch.Tensor, neighbours: int) -> torch.Tensor:
    """3D-GCN ``Pool_layer`` at the kept points: max of the features of each point's ``neighbours`` nearest
    others (self excluded), evaluated only where ``keep`` (B, M) selects, which gives the same values as pooling
    everywhere and subsetting afterwards."""
    near = torch.gather(index, 1, keep.unsqueeze(-1).expand(-1, -1, index.shape[-1]))[..., :neighbours]
    return gather_rows(features, near).max(dim=2).values
