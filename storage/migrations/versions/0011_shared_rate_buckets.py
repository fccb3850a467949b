"""shared rate buckets: every process of a PostgreSQL deployment spends one bucket a caller

Unlogged on PostgreSQL: a bucket is worth no WAL, and a crash that empties the
table only refills everyone's burst.  SQLite keeps the table (the schema is
one for both) but its processes use their own buckets.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-17 07:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "rate_buckets",
        sa.Column("key", sa.String(120), primary_key=True),
        sa.Column("level", sa.Float(), nullable=False),
        sa.Column("granted", sa.Float(), nullable=False),
        sa.Column("at", sa.Float(), nullable=False),
    )
    if op.get_bind().dialect.name == "postgresql":
        op.execute("ALTER TABLE rate_buckets SET UNLOGGED")


def downgrade() -> None:
    op.drop_table("rate_buckets")
