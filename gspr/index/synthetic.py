"""Synthetic unit vectors for testing and benchmarking indexes.

Isotropic random unit vectors in 256-d are the worst case for graph indexes (every point is almost equidistant
from every other, so "nearest" carries no structure); real descriptors lie near a low-dimensional set. The
clustered generator (a mixture of Gaussians on the sphere) is the more realistic default.
"""

from __future__ import annotations

import numpy as np


def unit_vectors(
    n: int, dim: int, rng: np.random.Generator, *, clusters: int = 0, spread: float = 1.5, chunk: int = 65536
) -> np.ndarray:
    """(n, dim) float32 unit vectors. ``clusters == 0``: uniform on the sphere. Otherwise each vector is a
    random one of ``clusters`` uniform centres plus Gaussian noise whose expected norm is ``spread`` (1.5 keeps
    clusters overlapping at 256-d), renormalised. Generated in chunks to bound float64 temporaries."""
    if n < 0 or dim < 1 or clusters < 0 or spread < 0:
        raise ValueError(f"unit_vectors: bad arguments n={n}, dim={dim}, clusters={clusters}, spread={spread}")
    centres = _normalised(rng.standard_normal((clusters, dim))) if clusters else None
    out = np.empty((n, dim), dtype=np.float32)
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        x = rng.standard_normal((m, dim))
        if centres is not None:
            x = centres[rng.integers(0, clusters, m)] + x * (spread / np.sqrt(dim))
        out[start : start + m] = _normalised(x)
    return out


def _normalised(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)
