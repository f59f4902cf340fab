"""Maps record the model their descriptors come from (``maps.model_id``, gspr.gdg.identity).

Maps created before this revision have none: they stay unbound until a descriptor first meets them (a window
query, an ingested window, described places with a ``model_id``), which binds them to that model.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("maps") as batch:
        batch.add_column(sa.Column("model_id", sa.String(64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("maps") as batch:
        batch.drop_column("model_id")
