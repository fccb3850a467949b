"""finished uploads are kept until they expire; expiry is indexed for purging

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 08:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import storage.types

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("uploads", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("completed_at", storage.types.UTCDateTime(timezone=True), nullable=True)
        )
        batch_op.create_index(batch_op.f("ix_uploads_expires_at"), ["expires_at"], unique=False)
    with op.batch_alter_table("transfer_sessions", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_transfer_sessions_expires_at"), ["expires_at"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("transfer_sessions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_transfer_sessions_expires_at"))
    with op.batch_alter_table("uploads", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_uploads_expires_at"))
        batch_op.drop_column("completed_at")
