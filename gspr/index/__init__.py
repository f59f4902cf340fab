"""Top-k nearest-neighbour search behind one interface (``VectorIndex``): exact (numpy) or HNSW (FAISS).

``make_index("exact" | "hnsw", dim, **params)`` builds one; ``load_index(path)`` reads back a saved one.
The FAISS backend is imported only when asked for, so exact search works without faiss installed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from gspr.index.base import PAD_DISTANCE, PAD_ID, PersistentIndex, VectorIndex, saved_kind
from gspr.index.exact import ExactConfig, ExactIndex

IndexKind = Literal["exact", "hnsw"]
INDEX_KINDS: tuple[str, ...] = ("exact", "hnsw")


def make_index(kind: IndexKind, dim: int = 256, **params) -> PersistentIndex:
    """A new empty index. ``params`` are the fields of the backend's config (``ExactConfig`` or
    ``gspr.index.faiss_index.HNSWConfig``, e.g. ``m=16, ef_search=128``)."""
    if kind == "exact":
        return ExactIndex(dim, ExactConfig(**params))
    if kind == "hnsw":
        from gspr.index.faiss_index import HNSWConfig, HNSWIndex

        return HNSWIndex(dim, HNSWConfig(**params))
    raise ValueError(f"kind: expected one of {INDEX_KINDS}, got {kind!r}")


def load_index(path: str | Path) -> PersistentIndex:
    """Read an index written by its ``save(path)``; the file records its kind."""
    kind = saved_kind(path)
    if kind == "exact":
        return ExactIndex.load(path)
    if kind == "hnsw":
        from gspr.index.faiss_index import HNSWIndex

        return HNSWIndex.load(path)
    raise ValueError(f"path: {path} does not hold a saved gspr index (kind {kind!r})")


__all__ = [
    "INDEX_KINDS",
    "PAD_DISTANCE",
    "PAD_ID",
    "ExactConfig",
    "ExactIndex",
    "IndexKind",
    "PersistentIndex",
    "VectorIndex",
    "load_index",
    "make_index",
]
