"""values apart from model edits: a node's value counter, and the time series of its variables

A value ingested (storage.values) moves the node's revision and updates its
variables' rows, but no longer re-renders the cached document:
``rendered_revision`` says which revision the document shows.  Every value is kept in ``series_points``,
keyed by (series, time), without a rowid on SQLite and partitioned by day
(with a default partition and a BRIN index on time) on PostgreSQL, and rolled up into
aligned windows (1 min and 1 h) in ``series_rollups`` as it comes.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-18 00:30:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql")


def upgrade() -> None:
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("rendered_revision", sa.Integer(), server_default="0", nullable=False)
        )
    nodes = sa.table("nodes", sa.column("revision", sa.Integer()), sa.column("rendered_revision"))
    op.execute(sa.update(nodes).values(rendered_revision=nodes.c.revision))
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        batch_op.alter_column("rendered_revision", server_default=None)
    stale = sa.column("rendered_revision") != sa.column("revision")
    op.create_index("ix_nodes_stale", "nodes", ["pk"], postgresql_where=stale, sqlite_where=stale)
    op.create_table(
        "series",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("node_pk", "name", name="uq_series_node_name"),
    )
    op.create_table(
        "series_points",
        sa.Column("series", sa.Integer(), nullable=False),
        sa.Column("t_us", sa.BigInteger(), nullable=False),
        sa.Column("num", sa.Float(), nullable=True),
        sa.Column("value", JSON, nullable=False),
        sa.Column("source", sa.String(length=8), nullable=False),
        sa.ForeignKeyConstraint(["series"], ["series.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("series", "t_us"),
        sqlite_with_rowid=False,
        postgresql_partition_by="RANGE (t_us)",
    )
    if op.get_bind().dialect.name == "postgresql":
        # the days to come get partitions of their own (storage.partitions); the rest lands here
        op.execute("CREATE TABLE series_points_default PARTITION OF series_points DEFAULT")
        op.create_index("ix_series_points_t_us", "series_points", ["t_us"], postgresql_using="brin")
    op.create_table(
        "series_rollups",
        sa.Column("series", sa.Integer(), nullable=False),
        sa.Column("width_us", sa.BigInteger(), nullable=False),
        sa.Column("t_us", sa.BigInteger(), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.Column("n_num", sa.Integer(), nullable=False),
        sa.Column("total", sa.Float(), nullable=True),
        sa.Column("low", sa.Float(), nullable=True),
        sa.Column("high", sa.Float(), nullable=True),
        sa.Column("first_t", sa.BigInteger(), nullable=True),
        sa.Column("first", sa.Float(), nullable=True),
        sa.Column("last_t", sa.BigInteger(), nullable=True),
        sa.Column("last", sa.Float(), nullable=True),
        sa.ForeignKeyConstraint(["series"], ["series.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("series", "width_us", "t_us"),
        sqlite_with_rowid=False,
    )


def downgrade() -> None:
    op.drop_table("series_rollups")
    op.drop_table("series_points")
    op.drop_table("series")
    op.drop_index("ix_nodes_stale", table_name="nodes")
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        batch_op.drop_column("rendered_revision")
