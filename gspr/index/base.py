"""The top-k search interface every index backend implements, plus the checks and locking they share.

A backend stores (id, vector) pairs and answers "the k stored vectors nearest to q" in squared L2 distance,
ascending. Ids are caller-chosen non-negative int64 (the service uses its place ids), so ``-1`` can pad rows
when fewer than k vectors are stored. The protocol is deliberately small (add / remove / search / len) so that a
SQL-backed backend such as pgvector fits it without pretending to be an in-memory structure.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

#: id written where a result row has fewer than k hits.
PAD_ID = -1
#: distance written beside PAD_ID.
PAD_DISTANCE = np.inf
#: bytes of a CPython int beyond the small-int cache, for memory estimates of id -> row dicts.
INT_OBJECT_BYTES = 28


@runtime_checkable
class VectorIndex(Protocol):
    """Top-k nearest-neighbour search over (id, vector) pairs in squared L2 distance."""

    dim: int

    def add(self, ids: np.ndarray, vectors: np.ndarray) -> None:
        """Insert the pairs; an id already stored has its vector replaced (upsert)."""
        ...

    def remove(self, ids: np.ndarray) -> int:
        """Forget these ids (unknown ids are ignored); return how many were stored."""
        ...

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(ids (q, k) int64, squared L2 distances (q, k) float32), nearest first; short rows padded with
        PAD_ID / PAD_DISTANCE."""
        ...

    def __len__(self) -> int: ...


@runtime_checkable
class PersistentIndex(VectorIndex, Protocol):
    """An in-memory index that can be written to one file and read back with ``gspr.index.load_index``."""

    kind: str

    def save(self, path: str | Path) -> None: ...


def check_ids(ids: np.ndarray, name: str = "ids") -> np.ndarray:
    """1-D int64 copy of ``ids``; rejects non-integers, negatives (-1 is the padding id) and duplicates."""
    arr = np.asarray(ids)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of ids, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected integer ids, got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=True)
    if arr.size and arr.min() < 0:
        raise ValueError(f"{name}: ids must be >= 0 ({PAD_ID} pads search results), got {int(arr.min())}")
    if np.unique(arr).size != arr.size:
        raise ValueError(f"{name}: ids must be unique within one call")
    return arr


def check_vectors(vectors: np.ndarray, dim: int, name: str = "vectors", rows: int | None = None) -> np.ndarray:
    """C-contiguous float32 (n, dim) view or copy of ``vectors``; rejects wrong shapes and non-finite values."""
    arr = np.asarray(vectors)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (n, {dim}), got {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name}: expected {rows} rows to match ids, got {arr.shape[0]}")
    if arr.size and not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return arr


def check_dim(dim: int) -> int:
    if dim < 1:
        raise ValueError(f"dim: expected a positive dimension, got {dim}")
    return int(dim)


def check_k(k: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k: expected a positive integer, got {k!r}")
    return int(k)


def empty_result(num_queries: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """All-padding search result."""
    return (
        np.full((num_queries, k), PAD_ID, dtype=np.int64),
        np.full((num_queries, k), PAD_DISTANCE, dtype=np.float32),
    )


class ReadWriteLock:
    """Many concurrent searches or one mutation at a time.

    Searches only read, so they may overlap (numpy and FAISS both release the GIL inside the heavy loops);
    a mutation waits for running searches and blocks new ones. Waiting writers are preferred, so a steady
    stream of searches cannot starve an upsert. Not reentrant.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._readers = 0
        self._writing = False
        self._writers_waiting = 0

    @contextmanager
    def read(self) -> Iterator[None]:
        with self._cond:
            while self._writing or self._writers_waiting:
                self._cond.wait()
            self._readers += 1
        try:
            yield
        finally:
            with self._cond:
                self._readers -= 1
                if self._readers == 0:
                    self._cond.notify_all()

    @contextmanager
    def write(self) -> Iterator[None]:
        with self._cond:
            self._writers_waiting += 1
            try:
                while self._writing or self._readers:
                    self._cond.wait()
            finally:
                self._writers_waiting -= 1
            self._writing = True
        try:
            yield
        finally:
            with self._cond:
                self._writing = False
                self._cond.notify_all()


def save_npz_atomic(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` (an .npz) through a temporary file and a rename, so that a crash
    mid-write leaves the previous file intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of an .npz written by ``save_npz_atomic`` (no pickles)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def saved_kind(path: str | Path) -> str | None:
    """The ``kind`` recorded in a saved index file, read without loading the rest."""
    with np.load(Path(path), allow_pickle=False) as data:
        return str(data["kind"]) if "kind" in data.files else None
