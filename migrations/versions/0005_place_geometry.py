"""Per-place geometry for verification (``place_geometry``) and each map's verification thresholds
(``map_verification``). Existing places get no row: they are ranked unverified until ingested again.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    place_id = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
    op.create_table(
        "place_geometry",
        sa.Column("place_id", place_id, sa.ForeignKey("places.id", ondelete="CASCADE"), primary_key=True,
                  autoincrement=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
    )
    op.create_table(
        "map_verification",
        sa.Column("map_id", sa.Integer(), sa.ForeignKey("maps.id", ondelete="CASCADE"), primary_key=True,
                  autoincrement=False),
        sa.Column("thresholds", sa.JSON(), nullable=False),
        sa.Column("updated_at", sa.Float(), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("map_verification")
    op.drop_table("place_geometry")
