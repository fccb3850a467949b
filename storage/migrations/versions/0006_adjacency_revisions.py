"""a revision counter of the adjacency, and which nodes each revision changed

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-13 11:20:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import storage.types

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    counter = op.create_table(
        "adjacency_revision",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_adjacency_revision")),
    )
    op.bulk_insert(counter, [{"id": 1, "revision": 0}])
    op.create_table(
        "adjacency_changes",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("node_id", sa.String(length=128), nullable=True),
        sa.Column("at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("pk", name=op.f("pk_adjacency_changes")),
    )
    with op.batch_alter_table("adjacency_changes", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_adjacency_changes_revision"), ["revision"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("adjacency_changes", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_adjacency_changes_revision"))
    op.drop_table("adjacency_changes")
    op.drop_table("adjacency_revision")
