"""Idempotency records name the job their request created (``idempotency_keys.job_id``).

A keyed query links its job in the job's own transaction, so a retry after the server died mid-request gets
the job instead of a 409 for the key's lifetime. Records written before this revision have none.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("idempotency_keys") as batch:
        batch.add_column(sa.Column("job_id", sa.String(32), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("idempotency_keys") as batch:
        batch.drop_column("job_id")
