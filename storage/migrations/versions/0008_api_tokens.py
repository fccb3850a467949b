"""api tokens and the token behind each transfer, upload and agent job

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-13 15:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

import storage.types

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.String(length=16), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("secret_sha256", sa.String(length=64), nullable=False),
        sa.Column(
            "scopes",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column(
            "node_prefixes",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column(
            "sites",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column("created_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("expires_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.Column("revoked_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_tokens")),
    )
    with op.batch_alter_table("agent_jobs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("token_id", sa.String(length=16), nullable=True))
        batch_op.create_index(batch_op.f("ix_agent_jobs_token_id"), ["token_id"], unique=False)

    with op.batch_alter_table("transfer_sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("token_id", sa.String(length=16), nullable=True))
        batch_op.create_index(
            batch_op.f("ix_transfer_sessions_token_id"), ["token_id"], unique=False
        )

    with op.batch_alter_table("uploads", schema=None) as batch_op:
        batch_op.add_column(sa.Column("token_id", sa.String(length=16), nullable=True))
        batch_op.create_index(batch_op.f("ix_uploads_token_id"), ["token_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("uploads", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_uploads_token_id"))
        batch_op.drop_column("token_id")

    with op.batch_alter_table("transfer_sessions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_transfer_sessions_token_id"))
        batch_op.drop_column("token_id")

    with op.batch_alter_table("agent_jobs", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_agent_jobs_token_id"))
        batch_op.drop_column("token_id")

    op.drop_table("api_tokens")
