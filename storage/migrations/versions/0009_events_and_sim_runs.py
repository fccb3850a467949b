"""the event log every process reads, and simulation runs as rows

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-13 19:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

import storage.types

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql")
LIVE = sa.text("state IN ('created', 'running', 'paused')")


def upgrade() -> None:
    op.create_table(
        "events",
        sa.Column(
            "seq",
            sa.BigInteger().with_variant(sa.Integer(), "sqlite"),
            autoincrement=True,
            nullable=False,
        ),
        sa.Column("topic", sa.String(length=200), nullable=False),
        sa.Column("kind", sa.String(length=32), nullable=False),
        sa.Column("data", JSON, nullable=False),
        sa.Column("at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("seq", name=op.f("pk_events")),
    )
    op.create_index("ix_events_topic_seq", "events", ["topic", "seq"], unique=False)
    op.create_index(op.f("ix_events_at"), "events", ["at"], unique=False)
    op.create_table(
        "sim_runs",
        sa.Column("n", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("robot", sa.String(length=200), nullable=False),
        sa.Column("request", JSON, nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("speed", sa.Float(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("log_offset_s", sa.Float(), nullable=False),
        sa.Column("public", JSON, nullable=False),
        sa.Column(
            "checkpoint",
            sa.LargeBinary().with_variant(postgresql.BYTEA(), "postgresql"),
            nullable=True,
        ),
        sa.Column("leader", sa.String(length=200), nullable=True),
        sa.Column("created_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("updated_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("n", name=op.f("pk_sim_runs")),
        sqlite_autoincrement=True,
    )
    op.create_index(
        "uq_sim_runs_live_robot",
        "sim_runs",
        ["robot"],
        unique=True,
        sqlite_where=LIVE,
        postgresql_where=LIVE,
    )


def downgrade() -> None:
    op.drop_index("uq_sim_runs_live_robot", table_name="sim_runs")
    op.drop_table("sim_runs")
    op.drop_index(op.f("ix_events_at"), table_name="events")
    op.drop_index("ix_events_topic_seq", table_name="events")
    op.drop_table("events")
