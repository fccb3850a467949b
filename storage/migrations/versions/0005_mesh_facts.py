"""what a stored mesh file is: bounds, size, units, up axis

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13 09:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("node_files", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column(
                "mesh", sa.JSON().with_variant(postgresql.JSONB(), "postgresql"), nullable=True
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("node_files", schema=None) as batch_op:
        batch_op.drop_column("mesh")
