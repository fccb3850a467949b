"""recorded poses of robots, for animations

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-13 09:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "pose_samples",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("site", sa.String(length=200), nullable=False),
        sa.Column("t", sa.Float(), nullable=False),
        sa.Column("node_id", sa.String(length=128), nullable=False),
        sa.Column(
            "joints", sa.JSON().with_variant(postgresql.JSONB(), "postgresql"), nullable=False
        ),
        sa.PrimaryKeyConstraint("pk"),
    )
    with op.batch_alter_table("pose_samples", schema=None) as batch_op:
        batch_op.create_index("ix_pose_samples_site_t", ["site", "t"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("pose_samples", schema=None) as batch_op:
        batch_op.drop_index("ix_pose_samples_site_t")
    op.drop_table("pose_samples")
