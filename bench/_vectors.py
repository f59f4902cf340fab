"""Synthetic unit vectors for testing and benchmarking indexes.

Isotropic random unit vectors in 256-d are the worst case for graph indexes: every point is almost equidistant
from every other, so "nearest" carries no structure and HNSW recall collapses as the set grows. Real
descriptors vary along few directions (nearby places look alike), so the realistic default is a mixture of
Gaussians on the sphere whose spread spans a low-dimensional subspace per cluster.
"""

from __future__ import annotations

import numpy as np


def unit_vectors(
    n: int,
    dim: int,
    rng: np.random.Generator,
    *,
    clusters: int = 0,
    spread: float = 1.5,
    intrinsic_dim: int = 16,
    chunk: int = 65536,
) -> np.ndarray:
    """(n, dim) float32 unit vectors.

    ``clusters == 0``: uniform on the sphere. Otherwise each vector is one of ``clusters`` uniform centres plus
    Gaussian noise of expected norm ``spread`` inside that cluster's own random ``intrinsic_dim``-dimensional
    subspace, renormalised (1.5 keeps clusters overlapping). Generated in chunks to bound float64 temporaries."""
    if n < 0 or dim < 1 or clusters < 0 or spread < 0 or (clusters and not 1 <= intrinsic_dim <= dim):
        raise ValueError(
            f"unit_vectors: bad arguments n={n}, dim={dim}, clusters={clusters}, spread={spread}, "
            f"intrinsic_dim={intrinsic_dim}"
        )
    out = np.empty((n, dim), dtype=np.float32)
    if clusters:
        centres = _normalised(rng.standard_normal((clusters, dim)))
        bases = np.linalg.qr(rng.standard_normal((clusters, dim, intrinsic_dim)))[0]  # orthonormal columns
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        if not clusters:
            out[start : start + m] = _normalised(rng.standard_normal((m, dim)))
            continue
        label = rng.integers(0, clusters, m)
        z = rng.standard_normal((m, intrinsic_dim)) * (spread / np.sqrt(intrinsic_dim))
        x = centres[label]
        order = np.argsort(label, kind="stable")
        bounds = np.searchsorted(label[order], np.arange(clusters + 1))
        for c in np.flatnonzero(np.diff(bounds)):
            rows = order[bounds[c] : bounds[c + 1]]
            x[rows] += z[rows] @ bases[c].T
        out[start : start + m] = _normalised(x)
    return out


def _normalised(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)
