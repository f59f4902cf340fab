"""pgvector for the benchmarks: a throw-away PostgreSQL from pgserver, and a map's ``place_vectors`` table (the
service's own schema, made by its migrations) bulk-loaded with binary COPY, searched exactly through the service's
``PgVectorIndex`` or through pgvector's HNSW index on the typed expression ``embedding::vector(dim)``.

The table's foreign keys point at ``places``; the load skips their checks (``session_replication_role =
replica``, as ``pg_restore --disable-triggers`` does) so that a million vectors need no million place rows. The
table, its indexes and the search statements are the service's.
"""

from __future__ import annotations

import os
import re
import struct
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from sqlalchemy import Engine, text

from gspr_service.store.db import make_engine
from gspr_service.store.migrate import upgrade
from gspr_service.store.models import Map
from gspr_service.store.pgvector_index import (
    PLACE_VECTORS,
    SEARCH_SQL,
    PgVectorIndex,
    vector_literal,
)

#: rows per COPY chunk (about 50 MB at 256 dims).
COPY_CHUNK = 50_000
#: memory for CREATE INDEX: pgvector builds the HNSW graph in memory when it fits (much faster than on disk);
#: 1M x 256-d vectors need about 1.5 GB.
MAINTENANCE_WORK_MEM = "4GB"
#: parallel workers beside the leader for CREATE INDEX (the development machine has 2 cores).
PARALLEL_MAINTENANCE_WORKERS = 1
HNSW_INDEX = "place_vectors_hnsw"

_SIGNATURE = b"PGCOPY\n\xff\r\n\x00" + struct.pack(">ii", 0, 0)
_TRAILER = struct.pack(">h", -1)


def start_postgres(root: Path) -> tuple[str, Callable[[], None]]:
    """(SQLAlchemy URL of a new pgserver PostgreSQL with pgvector under ``root``, a function that stops it)."""
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="gspr-xdg-"))
    import pgserver
    from pgserver._commands import pg_ctl

    server = pgserver.get_server(root / "pg", cleanup_mode=None)

    def stop() -> None:  # a throw-away server: no shutdown checkpoint
        pg_ctl(["-w", "-m", "immediate", "stop"], pgdata=server.pgdata, user=server.system_user)

    return server.get_uri().replace("postgresql://", "postgresql+psycopg://", 1), stop


def _copy_block(map_id: int, ids: np.ndarray, vectors: np.ndarray) -> bytes:
    """Rows (place_id bigint, map_id int, embedding vector) in COPY's binary tuple format; pgvector's binary
    form is int16 dim, int16 unused, then float4 values, all big-endian."""
    dim = vectors.shape[1]
    row = np.dtype([("fields", ">i2"), ("id_len", ">i4"), ("id", ">i8"), ("map_len", ">i4"), ("map", ">i4"),
                    ("vec_len", ">i4"), ("dim", ">i2"), ("unused", ">i2"), ("v", ">f4", (dim,))])
    out = np.zeros(len(ids), dtype=row)
    out["fields"], out["id_len"], out["map_len"], out["vec_len"] = 3, 8, 4, 4 + 4 * dim
    out["id"], out["map"], out["dim"], out["v"] = ids, map_id, dim, vectors
    return out.tobytes()


class PgVectorMap:
    """One map's vectors in a fresh database with the service's schema."""

    def __init__(self, url: str, dim: int):
        self.dim = dim
        self.engine: Engine = make_engine(url)
        upgrade(self.engine)
        with self.engine.begin() as conn:
            self.map_id = int(conn.execute(Map.__table__.insert().values(name="bench", descriptor_dim=dim,
                                                                          description="", created_at=time.time())
                                           .returning(Map.__table__.c.id)).scalar_one())
        self.index = PgVectorIndex(self.engine, self.map_id, dim)

    def load(self, ids: np.ndarray, vectors: np.ndarray) -> None:
        """Binary COPY into ``place_vectors`` (foreign-key checks off for this session), then ANALYZE."""
        raw = self.engine.raw_connection()
        try:
            with raw.driver_connection.cursor() as cur:
                cur.execute("SET session_replication_role = replica")
                with cur.copy(f"COPY {PLACE_VECTORS} (place_id, map_id, embedding) FROM STDIN (FORMAT BINARY)") as cp:
                    cp.write(_SIGNATURE)
                    for lo in range(0, len(ids), COPY_CHUNK):
                        cp.write(_copy_block(self.map_id, ids[lo:lo + COPY_CHUNK], vectors[lo:lo + COPY_CHUNK]))
                    cp.write(_TRAILER)
                cur.execute("SET session_replication_role = DEFAULT")
                cur.execute(f"ANALYZE {PLACE_VECTORS}")
            raw.commit()
        finally:
            raw.close()

    def settings(self) -> dict[str, str]:
        names = ("server_version", "shared_buffers", "work_mem", "max_parallel_workers_per_gather", "jit")
        with self.engine.connect() as conn:
            out = {n: conn.execute(text(f"SHOW {n}")).scalar_one() for n in names}
            out["pgvector"] = conn.execute(text("SELECT extversion FROM pg_extension WHERE extname = 'vector'")).scalar_one()
        return out

    def exact_plan(self, query: np.ndarray, k: int) -> str:
        """EXPLAIN of the service's search statement (``PgVectorIndex.search``)."""
        return self._explain(SEARCH_SQL, query, k)

    # -- HNSW -----------------------------------------------------------------------------------------------
    def build_hnsw(self, m: int, ef_construction: int) -> float:
        """CREATE INDEX ... USING hnsw on the typed expression; returns the build seconds."""
        raw = self.engine.raw_connection()
        try:
            with raw.driver_connection.cursor() as cur:
                cur.execute(f"SET maintenance_work_mem = '{MAINTENANCE_WORK_MEM}'")
                cur.execute(f"SET max_parallel_maintenance_workers = {PARALLEL_MAINTENANCE_WORKERS}")
                t0 = time.perf_counter()
                cur.execute(f"CREATE INDEX {HNSW_INDEX} ON {PLACE_VECTORS} USING hnsw "
                            f"((embedding::vector({self.dim})) vector_l2_ops) "
                            f"WITH (m = {m}, ef_construction = {ef_construction})")
                raw.commit()
                return time.perf_counter() - t0
        finally:
            raw.close()

    def hnsw_sql(self) -> str:
        typed = f"embedding::vector({self.dim})"
        return (f"SELECT place_id, {typed} <-> CAST(:q AS vector({self.dim})) AS d FROM {PLACE_VECTORS}"
                f" WHERE map_id = :m ORDER BY {typed} <-> CAST(:q AS vector({self.dim})) LIMIT :k")

    def hnsw_search(self, ef_search: int) -> Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]:
        """A ``search(queries, k)`` over the HNSW index with ``hnsw.ef_search`` set, one statement per query like
        ``PgVectorIndex.search``."""
        sql = text(self.hnsw_sql())
        conn = self.engine.connect()
        conn.execute(text(f"SET hnsw.ef_search = {int(ef_search)}"))
        conn.commit()

        def search(queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
            queries = np.asarray(queries, dtype=np.float32).reshape(-1, self.dim)
            ids = np.full((len(queries), k), -1, dtype=np.int64)
            dists = np.full((len(queries), k), np.inf, dtype=np.float32)
            for qi, q in enumerate(queries):
                rows = conn.execute(sql, {"q": vector_literal(q), "m": self.map_id, "k": k}).all()
                conn.rollback()
                for j, (pid, d) in enumerate(rows):
                    ids[qi, j], dists[qi, j] = pid, float(d) ** 2
            return ids, dists

        search.close = conn.close  # type: ignore[attr-defined]
        return search

    def hnsw_plan(self, query: np.ndarray, k: int) -> str:
        return self._explain(self.hnsw_sql(), query, k)

    def _explain(self, sql: str, query: np.ndarray, k: int) -> str:
        with self.engine.connect() as conn:
            rows = conn.execute(text("EXPLAIN " + sql), {"q": vector_literal(query), "m": self.map_id, "k": k}).all()
        return re.sub(r"'\[[^\]]*\]'", "'[q]'", "\n".join(r[0] for r in rows))  # the query vector, elided

    def table_mib(self) -> float:
        with self.engine.connect() as conn:
            return conn.execute(text(f"SELECT pg_total_relation_size('{PLACE_VECTORS}')")).scalar_one() / 2**20

    def index_mib(self) -> float:
        with self.engine.connect() as conn:
            return conn.execute(text(f"SELECT pg_relation_size('{HNSW_INDEX}')")).scalar_one() / 2**20

    def close(self) -> None:
        self.engine.dispose()
