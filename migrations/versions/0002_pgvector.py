"""pgvector: the ``place_vectors`` search table, on PostgreSQL servers that have the extension.

Elsewhere this revision changes nothing and the service searches with an in-process index instead.
Rows are kept in step with ``places`` by gspr_service.store.pgvector_index and rebuilt from it at start-up.

Revision ID: 0002
Revises: 0001
Create Date: 2026-05-10
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def _has_vector_extension(bind: sa.Connection) -> bool:
    if bind.dialect.name != "postgresql":
        return False
    row = bind.execute(sa.text("SELECT 1 FROM pg_available_extensions WHERE name = 'vector'")).first()
    return row is not None


def upgrade() -> None:
    bind = op.get_bind()
    if not _has_vector_extension(bind):
        return
    op.execute("CREATE EXTENSION IF NOT EXISTS vector")
    # untyped ``vector`` so that maps of any descriptor dimension share the table; search filters by map.
    op.execute(
        "CREATE TABLE place_vectors ("
        " place_id BIGINT PRIMARY KEY REFERENCES places(id) ON DELETE CASCADE,"
        " map_id INTEGER NOT NULL REFERENCES maps(id) ON DELETE CASCADE,"
        " embedding vector NOT NULL)"
    )
    op.execute("CREATE INDEX ix_place_vectors_map_id ON place_vectors (map_id)")


def downgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name == "postgresql":
        op.execute("DROP TABLE IF EXISTS place_vectors")
