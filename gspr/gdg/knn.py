"""k-nearest-neighbour graphs of point clouds, without a dense N x N matrix on CPU.

3D-GCN takes the J + 1 nearest points and drops the first, taken to be the point itself (as 3D-GCN's public code does).
No gradient flows through neighbour indices, so they are computed outside autograd: with a scipy cKDTree per
cloud on CPU (about 20 ms for 8192 points), and with a chunked distance + top-k on CUDA.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

#: query rows per block on the torch path; keeps the block's distance matrix at chunk x N.
_TORCH_CHUNK = 1024


def knn_tree(points: np.ndarray, k: int, workers: int = 1) -> np.ndarray:
    """(N, 3) -> (N, k) int64 indices of the k nearest other points, nearest first."""
    n = points.shape[0]
    if n <= k:
        raise ValueError(f"points: a cloud of {n} points has no {k} neighbours")
    _, idx = cKDTree(points).query(points, k=k + 1, workers=workers)
    return idx[:, 1:].astype(np.int64)


def knn_torch(vertices: torch.Tensor, k: int, chunk: int = _TORCH_CHUNK) -> torch.Tensor:
    """(B, N, 3) -> (B, N, k) by blocked squared distances and top-k (the path for CUDA tensors)."""
    b, n, _ = vertices.shape
    if n <= k:
        raise ValueError(f"vertices: a cloud of {n} points has no {k} neighbours")
    out = torch.empty((b, n, k), dtype=torch.long, device=vertices.device)
    v = vertices.detach()
    for start in range(0, n, chunk):
        block = v[:, start : start + chunk]
        dist = torch.cdist(block, v, compute_mode="donot_use_mm_for_euclid_dist")
        out[:, start : start + chunk] = dist.topk(k + 1, dim=-1, largest=False).indices[..., 1:]
    return out


def knn(vertices: torch.Tensor, k: int, workers: int = 1) -> torch.Tensor:
    """(B, N, 3) -> (B, N, k) neighbour indices on the vertices' device."""
    if vertices.ndim != 3 or vertices.shape[-1] != 3:
        raise ValueError(f"vertices: expected (B, N, 3), got {tuple(vertices.shape)}")
    if vertices.device.type != "cpu":
        return knn_torch(vertices, k)
    clouds = vertices.detach().to(torch.float64).numpy()
    return torch.from_numpy(np.stack([knn_tree(c, k, workers) for c in clouds]))
