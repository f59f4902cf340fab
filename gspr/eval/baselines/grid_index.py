"""The database part both baselines share: (n, rows, cols) descriptors in insertion order, checked on the way
in, searched one query at a time, top-k padded. Each baseline says only how a query ranks the entries."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


def query_and_candidates(query: np.ndarray, candidates: np.ndarray,
                         dtype: type = np.float32) -> tuple[np.ndarray, np.ndarray]:
    """The arguments of a column-shift distance as (query (R, C), candidates (m, R, C)); one (R, C) candidate
    is allowed."""
    q = np.asarray(query, dtype=dtype)
    c = np.asarray(candidates, dtype=dtype)
    if c.ndim == 2:
        c = c[None]
    if q.ndim != 2 or c.ndim != 3 or c.shape[1:] != q.shape:
        raise ValueError(f"candidates: expected shape (m, {q.shape[0]}, {q.shape[1]}), got {c.shape}")
    return q, c


class GridIndex:
    """Subclasses implement ``_rank``: for each query, (candidate entries, their distances)."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = tuple(shape)
        self._descriptors = np.zeros((0, *self.shape), dtype=np.float32)

    def __len__(self) -> int:
        return int(self._descriptors.shape[0])

    def _check(self, descriptors: np.ndarray, name: str) -> np.ndarray:
        d = np.asarray(descriptors, dtype=np.float32)
        if d.ndim == 2:
            d = d[None]
        if d.ndim != 3 or d.shape[1:] != self.shape:
            raise ValueError(f"{name}: expected shape (n, {self.shape[0]}, {self.shape[1]}), got {d.shape}")
        if not np.all(np.isfinite(d)):
            raise ValueError(f"{name}: contains NaN or infinite values")
        return d

    def add(self, descriptors: np.ndarray) -> None:
        """Append one (rows, cols) or several (n, rows, cols) descriptors."""
        self._descriptors = np.concatenate([self._descriptors, self._check(descriptors, "descriptors")])

    def _rank(self, queries: np.ndarray, k: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        raise NotImplementedError

    def search(self, query: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(indices (k,), distances (k,)) of one query."""
        idx, dist = self.search_many(self._check(query, "query"), k)
        return idx[0], dist[0]

    def search_many(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(indices (Q, k), distances (Q, k)) of each query's k nearest candidates, nearest first (ties: lower
        index); -1 / inf pad when there are fewer than k."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"k: expected a positive integer, got {k!r}")
        queries = self._check(queries, "queries")
        out_idx = np.full((queries.shape[0], k), -1, dtype=np.int64)
        out_dist = np.full((queries.shape[0], k), np.inf, dtype=np.float32)
        if len(self) == 0:
            return out_idx, out_dist
        for i, (cand, dist) in enumerate(self._rank(queries, k)):
            order = np.lexsort((cand, dist))[:k]
            out_idx[i, : order.size] = cand[order]
            out_dist[i, : order.size] = dist[order]
        return out_idx, out_dist


__all__ = ["GridIndex", "query_and_candidates"]
