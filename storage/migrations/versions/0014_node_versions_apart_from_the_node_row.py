"""a node's revision and times apart from its row, in node_versions

Every batch of values moves the revision of each node it writes.  In
``nodes`` that rewrote the whole wide row (the rendered document and the
JSON models): most of a SQLite batch's pages, and on PostgreSQL a new tuple
with every index updated.  In ``node_versions`` a move rewrites one narrow
row.  The rows are copied over, and back on a downgrade.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-18 10:45:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import storage.types

revision: str = "0014"
down_revision: str | None = "0013"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_COLUMNS = ("revision", "rendered_revision", "updated_at")


def _tables() -> tuple[sa.TableClause, sa.TableClause]:
    nodes = sa.table("nodes", sa.column("pk"), *(sa.column(c) for c in _COLUMNS))
    versions = sa.table("node_versions", sa.column("node_pk"), *(sa.column(c) for c in _COLUMNS))
    return nodes, versions


def upgrade() -> None:
    op.create_table(
        "node_versions",
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("rendered_revision", sa.Integer(), nullable=False),
        sa.Column("updated_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("node_pk"),
    )
    nodes, versions = _tables()
    op.execute(
        sa.insert(versions).from_select(
            ["node_pk", *_COLUMNS], sa.select(nodes.c.pk, *(nodes.c[c] for c in _COLUMNS))
        )
    )
    stale = sa.column("rendered_revision") != sa.column("revision")
    op.create_index(
        "ix_node_versions_stale",
        "node_versions",
        ["node_pk"],
        postgresql_where=stale,
        sqlite_where=stale,
    )
    op.drop_index("ix_nodes_stale", table_name="nodes")
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        for column in _COLUMNS:
            batch_op.drop_column(column)


def downgrade() -> None:
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        batch_op.add_column(sa.Column("revision", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("rendered_revision", sa.Integer(), nullable=True))
        batch_op.add_column(
            sa.Column("updated_at", storage.types.UTCDateTime(timezone=True), nullable=True)
        )
    nodes, versions = _tables()
    op.execute(
        sa.update(nodes).values(
            {
                c: sa.select(versions.c[c])
                .where(versions.c.node_pk == nodes.c.pk)
                .scalar_subquery()
                for c in _COLUMNS
            }
        )
    )
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        for column in _COLUMNS:
            batch_op.alter_column(column, nullable=False)
    stale = sa.column("rendered_revision") != sa.column("revision")
    op.create_index("ix_nodes_stale", "nodes", ["pk"], postgresql_where=stale, sqlite_where=stale)
    op.drop_index("ix_node_versions_stale", table_name="node_versions")
    op.drop_table("node_versions")
