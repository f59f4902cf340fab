"""A ``VectorIndex`` kept in PostgreSQL with pgvector: the ``place_vectors`` table of migration 0002.

One instance serves one map (rows are filtered by ``map_id``). Search is exact (sequential scan ordered by
L2 distance); rows cascade away with their place, and ``sync_from_places`` re-adds any a crash left out.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy import Engine, bindparam, text

from gspr_service.store.vectors import stack_descriptors

PLACE_VECTORS = "place_vectors"
#: one query's top-k (parameters q: the vector literal, m: the map id, k): an exact scan of the map's rows.
SEARCH_SQL = (f"SELECT place_id, embedding <-> CAST(:q AS vector) AS d FROM {PLACE_VECTORS}"
              " WHERE map_id = :m ORDER BY d, place_id LIMIT :k")


def vector_literal(v: np.ndarray) -> str:
    """pgvector's text form of a vector."""
    # float32 -> Python float is exact, and repr round-trips, so the stored float4 equals the input.
    return "[" + ",".join(repr(x) for x in v.astype(np.float32).tolist()) + "]"


class PgVectorIndex:
    def __init__(self, engine: Engine, map_id: int, dim: int):
        self.engine, self.map_id, self.dim = engine, map_id, dim

    def add(self, ids: np.ndarray, vectors: np.ndarray) -> None:
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        vectors = np.asarray(vectors, dtype=np.float32).reshape(len(ids), self.dim)
        if len(ids) == 0:
            return
        rows = [{"p": int(i), "m": self.map_id, "e": vector_literal(v)} for i, v in zip(ids, vectors)]
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    f"INSERT INTO {PLACE_VECTORS} (place_id, map_id, embedding) VALUES (:p, :m, CAST(:e AS vector))"
                    " ON CONFLICT (place_id) DO UPDATE SET embedding = EXCLUDED.embedding"
                ),
                rows,
            )

    def remove(self, ids: np.ndarray) -> int:
        """Delete these ids' rows; returns how many were stored."""
        ids = [int(i) for i in np.asarray(ids, dtype=np.int64).reshape(-1)]
        if not ids:
            return 0
        stmt = text(f"DELETE FROM {PLACE_VECTORS} WHERE map_id = :m AND place_id IN :ids").bindparams(
            bindparam("ids", expanding=True)
        )
        with self.engine.begin() as conn:
            return int(conn.execute(stmt, {"m": self.map_id, "ids": ids}).rowcount)

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        queries = np.asarray(queries, dtype=np.float32).reshape(-1, self.dim)
        ids = np.full((len(queries), k), -1, dtype=np.int64)
        dists = np.full((len(queries), k), np.inf, dtype=np.float32)
        stmt = text(SEARCH_SQL)
        with self.engine.connect() as conn:
            for qi, q in enumerate(queries):
                rows = conn.execute(stmt, {"q": vector_literal(q), "m": self.map_id, "k": k}).all()
                for j, (pid, d) in enumerate(rows):
                    ids[qi, j] = pid
                    dists[qi, j] = float(d) ** 2  # pgvector's <-> is L2; the protocol returns squared L2
        return ids, dists

    def __len__(self) -> int:
        with self.engine.connect() as conn:
            return int(conn.execute(text(f"SELECT count(*) FROM {PLACE_VECTORS} WHERE map_id = :m"), {"m": self.map_id}).scalar_one())

    def sync_from_places(self, database_role: str) -> int:
        """Add the rows of this map's database places that the table lacks; returns how many were added."""
        with self.engine.connect() as conn:
            missing = conn.execute(
                text(
                    "SELECT p.id, p.descriptor FROM places p JOIN traversals t ON t.id = p.traversal_id"
                    f" LEFT JOIN {PLACE_VECTORS} v ON v.place_id = p.id"
                    " WHERE p.map_id = :m AND t.role = :r AND v.place_id IS NULL ORDER BY p.id"
                ),
                {"m": self.map_id, "r": database_role},
            ).all()
        if missing:
            self.add(np.array([r[0] for r in missing]), stack_descriptors([bytes(r[1]) for r in missing], self.dim))
        return len(missing)
