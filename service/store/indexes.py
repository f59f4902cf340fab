"""One search index per map, kept consistent with the ``places`` table.

Only places of ``database`` traversals are searchable. The index is a ``gspr.index.VectorIndex``: in-process
(``exact``/``hnsw`` from ``gspr.index.make_index``) or pgvector on PostgreSQL (``PgVectorIndex``). It is
rebuilt (in-process) or synced (pgvector) from the table at start-up, and updated after every commit that
adds or removes places, so a crash between the two heals on the next start.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import numpy as np
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from gspr_service.core.config import IndexKind
from gspr_service.store.db import is_postgres
from gspr_service.store.migrate import has_table
from gspr_service.store.models import Map, Place, Traversal
from gspr_service.store.pgvector_index import PLACE_VECTORS, PgVectorIndex
from gspr_service.store.vectors import stack_descriptors

if TYPE_CHECKING:
    from gspr.index import VectorIndex

DATABASE_ROLE = "database"


def resolve_index_kind(engine: Engine, requested: IndexKind) -> str:
    """``auto`` means pgvector when this is PostgreSQL with the extension's table, else exact search."""
    pg_ready = is_postgres(engine) and has_table(engine, PLACE_VECTORS)
    if requested == "pgvector" and not pg_ready:
        raise ValueError("index_kind: pgvector needs PostgreSQL with the vector extension (migration 0002)")
    if requested == "auto":
        return "pgvector" if pg_ready else "exact"
    return requested


class MapIndexes:
    def __init__(self, engine: Engine, kind: IndexKind = "auto"):
        self.engine = engine
        self.kind = resolve_index_kind(engine, kind)
        self._indexes: dict[int, VectorIndex] = {}
        self._lock = threading.RLock()
        self.loaded = False

    def _new(self, map_id: int, dim: int) -> "VectorIndex":
        if self.kind == "pgvector":
            return PgVectorIndex(self.engine, map_id, dim)
        from gspr.index import make_index

        return make_index(self.kind, dim)

    def _get(self, map_id: int, dim: int) -> "VectorIndex":
        index = self._indexes.get(map_id)
        if index is None:
            index = self._indexes[map_id] = self._new(map_id, dim)
        return index

    def rebuild(self, session: Session) -> dict[int, int]:
        """Load every map's searchable places; returns the number of vectors per map id."""
        sizes: dict[int, int] = {}
        with self._lock:
            self._indexes.clear()
            for m in session.scalars(select(Map)).all():
                index = self._get(m.id, m.descriptor_dim)
                if isinstance(index, PgVectorIndex):
                    index.sync_from_places(DATABASE_ROLE)
                else:
                    rows = session.execute(
                        select(Place.id, Place.descriptor)
                        .join(Traversal, Traversal.id == Place.traversal_id)
                        .where(Place.map_id == m.id, Traversal.role == DATABASE_ROLE)
                        .order_by(Place.id)
                    ).all()
                    if rows:
                        ids = np.array([r[0] for r in rows], dtype=np.int64)
                        index.add(ids, stack_descriptors([r[1] for r in rows], m.descriptor_dim))
                sizes[m.id] = len(index)
            self.loaded = True
        return sizes

    def add(self, map_id: int, dim: int, ids: np.ndarray, vectors: np.ndarray) -> None:
        with self._lock:
            self._get(map_id, dim).add(np.asarray(ids, dtype=np.int64), np.asarray(vectors, dtype=np.float32))

    def remove(self, map_id: int, dim: int, ids: np.ndarray) -> None:
        with self._lock:
            self._get(map_id, dim).remove(np.asarray(ids, dtype=np.int64))

    def drop(self, map_id: int) -> None:
        with self._lock:
            self._indexes.pop(map_id, None)

    def search(self, map_id: int, dim: int, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            return self._get(map_id, dim).search(np.asarray(queries, dtype=np.float32).reshape(-1, dim), k)

    def size(self, map_id: int, dim: int) -> int:
        with self._lock:
            return len(self._get(map_id, dim))
