"""Exact (brute-force) top-k search in numpy.

Why numpy rather than FAISS ``IndexFlatL2``: timed side by side on the development machine (100k x 256 unit
vectors), a single-query top-10 was several times faster in numpy (one matrix-vector product over the stored
matrix) than in ``IndexIDMap2(IndexFlatL2)``; only large query batches favoured FAISS, and the service answers
queries one at a time (``bench/index_search.py --backends exact,faiss-flat`` times both). numpy also makes
upsert and removal cheap (swap with the last row) and lets the result be exact, not merely "exact up to float32
cancellation":

1. rank all rows by the expansion ``|x|^2 - 2 x.q`` in float32 (fast, but rounding can swap near-ties);
2. recompute the true distance ``sum((x - q)^2)`` in float64 for the best ``k + margin`` candidates;
3. accept when the k-th true distance is below the smallest distance any non-candidate could have given a
   rigorous bound on the float32 error; otherwise widen the candidate set (4x) and repeat.

Results are ordered by (distance, id), so equal distances come back in a deterministic order.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gspr.index.base import (
    INT_OBJECT_BYTES,
    ReadWriteLock,
    check_dim,
    check_ids,
    check_k,
    check_vectors,
    empty_result,
    load_npz,
    save_npz_atomic,
)

_EPS32 = float(np.finfo(np.float32).eps)

@dataclass(frozen=True)
class ExactConfig:
    #: extra candidates re-scored in float64 beyond k; more means fewer retries on near-ties.
    refine_margin: int = 32
    #: cap on the (queries x rows) float32 score block kept in memory at once (2^24 floats = 64 MiB).
    max_block_elems: int = 1 << 24
    #: safety factor on the textbook float32 dot-product error bound (dim * eps * |x| |q|).
    error_bound_factor: float = 2.0
    #: batches up to this many queries take numpy's single-threaded einsum instead of a BLAS product: on a
    #: shared 2-core machine a one-query BLAS call waits on waking its worker threads far longer than the
    #: product takes at 10k rows; larger batches amortise BLAS threading.
    einsum_max_queries: int = 4

    def __post_init__(self) -> None:
        if self.refine_margin < 0:
            raise ValueError(f"refine_margin: expected >= 0, got {self.refine_margin}")
        if self.max_block_elems < 1:
            raise ValueError(f"max_block_elems: expected >= 1, got {self.max_block_elems}")
        if self.error_bound_factor < 1.0:
            raise ValueError(f"error_bound_factor: expected >= 1, got {self.error_bound_factor}")


class ExactIndex:
    """Brute-force squared-L2 index with upsert and removal; thread-safe (concurrent searches, exclusive
    mutations)."""

    kind = "exact"

    def __init__(self, dim: int = 256, config: ExactConfig | None = None):
        self.dim = check_dim(dim)
        self.config = config or ExactConfig()
        self._lock = ReadWriteLock()
        self._n = 0
        self._vectors = np.empty((0, self.dim), dtype=np.float32)
        self._sq_norms = np.empty(0, dtype=np.float32)
        self._ids = np.empty(0, dtype=np.int64)
        self._row_of: dict[int, int] = {}

    def __len__(self) -> int:
        return self._n

    def memory_bytes(self) -> int:
        """Approximate resident size: the arrays (with spare capacity) plus the id -> row dict and its ints."""
        with self._lock.read():
            arrays = self._vectors.nbytes + self._sq_norms.nbytes + self._ids.nbytes
            return int(arrays + sys.getsizeof(self._row_of) + INT_OBJECT_BYTES * 2 * len(self._row_of))

    def ids(self) -> np.ndarray:
        """The stored ids, in storage order."""
        with self._lock.read():
            return self._ids[: self._n].copy()

    # -- mutation -------------------------------------------------------------------------------------------
    def add(self, ids: np.ndarray, vectors: np.ndarray) -> None:
        ids = check_ids(ids)
        vectors = check_vectors(vectors, self.dim, rows=ids.size)
        with self._lock.write():
            if self._row_of:
                get = self._row_of.get
                rows = np.fromiter((get(i, -1) for i in ids.tolist()), dtype=np.int64, count=ids.size)
            else:  # bulk load into an empty index: nothing to replace
                rows = np.full(ids.size, -1, dtype=np.int64)
            old = rows >= 0
            if old.any():
                self._write_rows(rows[old], vectors[old])
            new_ids, new_vectors = (ids[~old], vectors[~old]) if old.any() else (ids, vectors)
            n_new = new_ids.size
            if n_new:
                self._reserve(self._n + n_new)
                start = self._n
                self._ids[start : start + n_new] = new_ids
                self._write_rows(slice(start, start + n_new), new_vectors)  # a slice copies ~25x faster
                self._row_of.update(zip(new_ids.tolist(), range(start, start + n_new)))
                self._n += n_new

    def remove(self, ids: np.ndarray) -> int:
        ids = check_ids(ids)
        removed = 0
        with self._lock.write():
            for i in ids.tolist():
                row = self._row_of.pop(i, None)
                if row is None:
                    continue
                last = self._n - 1
                if row != last:  # move the last row into the hole
                    moved = int(self._ids[last])
                    self._vectors[row] = self._vectors[last]
                    self._sq_norms[row] = self._sq_norms[last]
                    self._ids[row] = moved
                    self._row_of[moved] = row
                self._n = last
                removed += 1
        return removed

    def _write_rows(self, rows: np.ndarray | slice, vectors: np.ndarray) -> None:
        self._vectors[rows] = vectors
        self._sq_norms[rows] = np.einsum("ij,ij->i", vectors, vectors)

    def _reserve(self, capacity: int) -> None:
        if capacity <= self._vectors.shape[0]:
            return
        new_cap = max(capacity, 2 * self._vectors.shape[0], 1024)
        vectors = np.empty((new_cap, self.dim), dtype=np.float32)
        vectors[: self._n] = self._vectors[: self._n]
        sq_norms = np.empty(new_cap, dtype=np.float32)
        sq_norms[: self._n] = self._sq_norms[: self._n]
        ids = np.empty(new_cap, dtype=np.int64)
        ids[: self._n] = self._ids[: self._n]
        self._vectors, self._sq_norms, self._ids = vectors, sq_norms, ids

    # -- search ---------------------------------------------------------------------------------------------
    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        k = check_k(k)
        queries = check_vectors(queries, self.dim, name="queries")
        with self._lock.read():
            n = self._n
            out_ids, out_dist = empty_result(queries.shape[0], k)
            if n == 0 or queries.shape[0] == 0:
                return out_ids, out_dist
            vectors, sq_norms, ids = self._vectors[:n], self._sq_norms[:n], self._ids[:n]
            max_norm = float(np.sqrt(sq_norms.max()))
            block = max(1, self.config.max_block_elems // n)
            for start in range(0, queries.shape[0], block):
                q = queries[start : start + block]
                if q.shape[0] <= self.config.einsum_max_queries:
                    dots = np.stack([np.einsum("ij,j->i", vectors, qi) for qi in q])
                else:
                    dots = q @ vectors.T
                scores = sq_norms[None, :] - 2.0 * dots  # |x|^2 - 2 x.q, float32
                for j in range(q.shape[0]):
                    rows, dist = self._exact_topk(q[j], scores[j], vectors, ids, max_norm, k)
                    out_ids[start + j, : rows.size] = ids[rows]
                    out_dist[start + j, : rows.size] = dist
            return out_ids, out_dist

    def _exact_topk(
        self, q: np.ndarray, scores: np.ndarray, vectors: np.ndarray, ids: np.ndarray, max_norm: float, k: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows and float64-true distances of the k nearest stored vectors to ``q`` (steps 1-3 above)."""
        n = scores.size
        k_eff = min(k, n)
        q_norm = float(np.linalg.norm(q.astype(np.float64)))
        # |fl(approx) - true| <= bound for every row: dot-product error plus the norm's and the subtraction's.
        bound = self.config.error_bound_factor * (self.dim + 4) * _EPS32 * (max_norm + q_norm) ** 2
        c = min(n, k_eff + self.config.refine_margin)
        while True:
            if c < n:
                cand = np.argpartition(scores, c - 1)[:c]
                floor = float(scores[cand].max()) + q_norm**2 - bound  # no non-candidate is nearer than this
            else:
                cand = np.arange(n)
                floor = np.inf
            diff = vectors[cand].astype(np.float64) - q.astype(np.float64)
            dist = np.einsum("ij,ij->i", diff, diff)
            order = np.lexsort((ids[cand], dist))[:k_eff]
            if dist[order[-1]] < floor:
                return cand[order], dist[order].astype(np.float32)
            c = min(n, 4 * c)

    # -- persistence ----------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        with self._lock.read():
            save_npz_atomic(
                path,
                {
                    "kind": np.array(self.kind),
                    "dim": np.array(self.dim),
                    "ids": self._ids[: self._n],
                    "vectors": self._vectors[: self._n],
                },
            )

    @classmethod
    def load(cls, path: str | Path, config: ExactConfig | None = None) -> "ExactIndex":
        data = load_npz(path)
        if str(data.get("kind")) != cls.kind:
            raise ValueError(f"path: {path} holds a {data.get('kind')!s} index, not {cls.kind}")
        index = cls(int(data["dim"]), config)
        index.add(data["ids"], data["vectors"])
        return index


__all__ = ["ExactConfig", "ExactIndex"]
