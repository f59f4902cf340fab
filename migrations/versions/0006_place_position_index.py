"""An index on a place's map and ground position, for verification's neighbour search (the places near a
verified pose).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-24
"""

from __future__ import annotations

from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_places_map_xy", "places", ["map_id", "x", "y"])


def downgrade() -> None:
    op.drop_index("ix_places_map_xy", table_name="places")
