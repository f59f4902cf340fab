"""Initial schema: maps, traversals, window blobs, jobs, places, idempotency keys.

Revision ID: 0001
Revises:
Create Date: 2026-05-10
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

PlaceId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "maps",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("descriptor_dim", sa.Integer(), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
    )
    op.create_table(
        "traversals",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("map_id", sa.Integer(), sa.ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("source", sa.JSON(), nullable=True),
        sa.Column("expected_windows", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.Float(), nullable=False),
        sa.UniqueConstraint("map_id", "name", name="uq_traversal_name"),
    )
    op.create_index("ix_traversals_map_id", "traversals", ["map_id"])
    op.create_table(
        "window_blobs",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("format", sa.String(8), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
    )
    op.create_index("ix_window_blobs_sha256", "window_blobs", ["sha256"])
    op.create_table(
        "jobs",
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("map_id", sa.Integer(), sa.ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("max_attempts", sa.Integer(), nullable=False),
        sa.Column("lease_token", sa.String(32), nullable=True),
        sa.Column("lease_expires_at", sa.Float(), nullable=True),
        sa.Column("progress", sa.Float(), nullable=False),
        sa.Column("stage", sa.String(64), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("blob_id", sa.Integer(), sa.ForeignKey("window_blobs.id", ondelete="SET NULL"), nullable=True),
        sa.Column(
            "traversal_id", sa.Integer(), sa.ForeignKey("traversals.id", ondelete="CASCADE"), nullable=True
        ),
        sa.Column("window_index", sa.Integer(), nullable=True),
        sa.Column("result", sa.JSON(), nullable=True),
        sa.Column("created_at", sa.Float(), nullable=False),
        sa.Column("updated_at", sa.Float(), nullable=False),
        sa.Column("finished_at", sa.Float(), nullable=True),
        sa.UniqueConstraint("traversal_id", "window_index", name="uq_job_window"),
    )
    op.create_index("ix_jobs_map_id", "jobs", ["map_id"])
    op.create_index("ix_jobs_traversal_id", "jobs", ["traversal_id"])
    op.create_index("ix_jobs_status_lease", "jobs", ["status", "lease_expires_at"])
    op.create_table(
        "places",
        sa.Column("id", PlaceId, primary_key=True, autoincrement=True),
        sa.Column("map_id", sa.Integer(), sa.ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
        sa.Column(
            "traversal_id", sa.Integer(), sa.ForeignKey("traversals.id", ondelete="CASCADE"), nullable=False
        ),
        sa.Column("window_index", sa.Integer(), nullable=False),
        sa.Column("window_id", sa.String(256), nullable=True),
        sa.Column("timestamp", sa.Float(), nullable=False),
        sa.Column("pose", sa.JSON(), nullable=False),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("z", sa.Float(), nullable=False),
        sa.Column("descriptor", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.Float(), nullable=False),
        sa.UniqueConstraint("traversal_id", "window_index", name="uq_place_window"),
    )
    op.create_index("ix_places_map_id", "places", ["map_id"])
    op.create_index("ix_places_traversal_id", "places", ["traversal_id"])
    op.create_table(
        "idempotency_keys",
        sa.Column("principal", sa.String(64), primary_key=True),
        sa.Column("key", sa.String(255), primary_key=True),
        sa.Column("request_hash", sa.String(64), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("response_status", sa.Integer(), nullable=True),
        sa.Column("response_content_type", sa.String(128), nullable=True),
        sa.Column("response_body", sa.LargeBinary(), nullable=True),
        sa.Column("created_at", sa.Float(), nullable=False),
    )
    op.create_index("ix_idempotency_keys_created_at", "idempotency_keys", ["created_at"])


def downgrade() -> None:
    for table in ("idempotency_keys", "places", "jobs", "window_blobs", "traversals", "maps"):
        op.drop_table(table)
