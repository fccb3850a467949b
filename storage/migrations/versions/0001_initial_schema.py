"""initial schema

Revision ID: 0001
Revises:
Create Date: 2026-12-13 06:08:31.897737
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

import storage.types

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "device_types",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("version", sa.String(length=64), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("label", sa.String(length=200), nullable=True),
        sa.Column("description", sa.String(), nullable=False),
        sa.Column("node_kind", sa.String(length=64), nullable=True),
        sa.Column("max_network_variables", sa.Integer(), nullable=False),
        sa.Column(
            "template",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column("created_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("released_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.Column("deprecated_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("name", "version", name="uq_device_type_version"),
    )
    op.create_table(
        "performance_artefacts",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("device_type", sa.String(length=64), nullable=False),
        sa.Column("model", sa.String(length=64), nullable=False),
        sa.Column("version", sa.String(length=64), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("media_type", sa.String(length=100), nullable=False),
        sa.Column("description", sa.String(), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("size", sa.Integer(), nullable=False),
        sa.Column(
            "content",
            sa.LargeBinary().with_variant(postgresql.BYTEA(), "postgresql"),
            nullable=False,
        ),
        sa.Column("created_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("released_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.Column("deprecated_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("device_type", "model", "version", name="uq_artefact_version"),
    )
    with op.batch_alter_table("performance_artefacts", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_performance_artefacts_sha256"), ["sha256"], unique=False
        )

    op.create_table(
        "tag_sightings",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("tag", sa.String(length=64), nullable=False),
        sa.Column("node_id", sa.String(length=128), nullable=False),
        sa.Column("reader", sa.String(length=200), nullable=True),
        sa.Column("seen_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("pk"),
    )
    with op.batch_alter_table("tag_sightings", schema=None) as batch_op:
        batch_op.create_index("ix_tag_sightings_tag_time", ["tag", "seen_at"], unique=False)

    op.create_table(
        "nodes",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("id", sa.String(length=128), nullable=False),
        sa.Column("neuron_id", sa.String(length=12), nullable=True),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column(
            "name_key",
            sa.String(length=200).with_variant(sa.String(length=200, collation="C"), "postgresql"),
            nullable=False,
        ),
        sa.Column("kind", sa.String(length=64), nullable=True),
        sa.Column("device_type", sa.String(length=64), nullable=True),
        sa.Column("device_type_version", sa.String(length=64), nullable=True),
        sa.Column("site", sa.String(length=200), nullable=True),
        sa.Column("building", sa.String(length=200), nullable=True),
        sa.Column("floor", sa.String(length=200), nullable=True),
        sa.Column("room", sa.String(length=200), nullable=True),
        sa.Column("x", sa.Float(), nullable=True),
        sa.Column("y", sa.Float(), nullable=True),
        sa.Column("z", sa.Float(), nullable=True),
        sa.Column(
            "performance",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column("perf_ref", sa.String(length=300), nullable=True),
        sa.Column(
            "control",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column(
            "localisation",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("created_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("updated_at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column(
            "document",
            sa.LargeBinary().with_variant(postgresql.BYTEA(), "postgresql"),
            nullable=False,
        ),
        sa.Column("lom_offset", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["device_type", "device_type_version"],
            ["device_types.name", "device_types.version"],
            name="fk_nodes_device_type",
        ),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("id"),
        sa.UniqueConstraint("neuron_id"),
    )
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        batch_op.create_index(
            "ix_nodes_device_type", ["device_type", "device_type_version"], unique=False
        )
        batch_op.create_index(batch_op.f("ix_nodes_kind"), ["kind"], unique=False)
        batch_op.create_index(batch_op.f("ix_nodes_name_key"), ["name_key"], unique=False)
        batch_op.create_index(batch_op.f("ix_nodes_perf_ref"), ["perf_ref"], unique=False)
        batch_op.create_index("ix_nodes_place", ["site", "building", "floor", "room"], unique=False)

    op.create_table(
        "edges",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("src_pk", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("dst_id", sa.String(length=128), nullable=False),
        sa.Column("difficulty", sa.Float(), nullable=False),
        sa.Column("kind", sa.String(length=64), nullable=False),
        sa.Column("step_free", sa.Boolean(), nullable=False),
        sa.Column("direction", sa.String(length=16), nullable=False),
        sa.Column("label", sa.String(length=200), nullable=True),
        sa.ForeignKeyConstraint(
            ["dst_id"],
            ["nodes.id"],
        ),
        sa.ForeignKeyConstraint(["src_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
    )
    with op.batch_alter_table("edges", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_edges_dst_id"), ["dst_id"], unique=False)
        batch_op.create_index(batch_op.f("ix_edges_kind"), ["kind"], unique=False)
        batch_op.create_index(batch_op.f("ix_edges_src_pk"), ["src_pk"], unique=False)

    op.create_table(
        "network_variables",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("block", sa.String(length=64), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("direction", sa.String(length=3), nullable=False),
        sa.Column("type", sa.String(length=64), nullable=False),
        sa.Column("type_number", sa.Integer(), nullable=True),
        sa.Column(
            "value",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=True,
        ),
        sa.Column("updated_at", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.Column("service", sa.String(length=16), nullable=False),
        sa.Column("description", sa.String(length=200), nullable=False),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("node_pk", "name", name="uq_nv_node_name"),
    )
    with op.batch_alter_table("network_variables", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_network_variables_node_pk"), ["node_pk"], unique=False)
        batch_op.create_index(batch_op.f("ix_network_variables_type"), ["type"], unique=False)

    op.create_table(
        "node_history",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("at", storage.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("model", sa.String(length=32), nullable=False),
        sa.Column(
            "change",
            sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql"),
            nullable=False,
        ),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("node_pk", "revision", name="uq_history_node_revision"),
    )
    op.create_table(
        "static_features",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("guid", sa.String(length=128), nullable=False),
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=64), nullable=False),
        sa.Column("label", sa.String(length=200), nullable=False),
        sa.Column("x", sa.Float(), nullable=True),
        sa.Column("y", sa.Float(), nullable=True),
        sa.Column("z", sa.Float(), nullable=True),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("guid"),
    )
    with op.batch_alter_table("static_features", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_static_features_kind"), ["kind"], unique=False)
        batch_op.create_index(batch_op.f("ix_static_features_node_pk"), ["node_pk"], unique=False)

    op.create_table(
        "tags",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("tag", sa.String(length=64), nullable=False),
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("label", sa.String(length=200), nullable=True),
        sa.Column("reader", sa.String(length=200), nullable=True),
        sa.Column("last_seen", storage.types.UTCDateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("tag"),
    )
    with op.batch_alter_table("tags", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_tags_kind"), ["kind"], unique=False)
        batch_op.create_index(batch_op.f("ix_tags_node_pk"), ["node_pk"], unique=False)

    op.create_table(
        "nv_connections",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("node_pk", sa.Integer(), nullable=False),
        sa.Column("source_nv", sa.String(length=64), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("target_node", sa.String(length=128), nullable=False),
        sa.Column("target_nv", sa.String(length=64), nullable=False),
        sa.ForeignKeyConstraint(
            ["node_pk", "source_nv"],
            ["network_variables.node_pk", "network_variables.name"],
            name="fk_connection_source",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(["node_pk"], ["nodes.pk"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(
            ["target_node"],
            ["nodes.id"],
        ),
        sa.PrimaryKeyConstraint("pk"),
    )
    with op.batch_alter_table("nv_connections", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_nv_connections_node_pk"), ["node_pk"], unique=False)
        batch_op.create_index(
            "ix_nv_connections_target", ["target_node", "target_nv"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("nv_connections", schema=None) as batch_op:
        batch_op.drop_index("ix_nv_connections_target")
        batch_op.drop_index(batch_op.f("ix_nv_connections_node_pk"))

    op.drop_table("nv_connections")
    with op.batch_alter_table("tags", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_tags_node_pk"))
        batch_op.drop_index(batch_op.f("ix_tags_kind"))

    op.drop_table("tags")
    with op.batch_alter_table("static_features", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_static_features_node_pk"))
        batch_op.drop_index(batch_op.f("ix_static_features_kind"))

    op.drop_table("static_features")
    op.drop_table("node_history")
    with op.batch_alter_table("network_variables", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_network_variables_type"))
        batch_op.drop_index(batch_op.f("ix_network_variables_node_pk"))

    op.drop_table("network_variables")
    with op.batch_alter_table("edges", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_edges_src_pk"))
        batch_op.drop_index(batch_op.f("ix_edges_kind"))
        batch_op.drop_index(batch_op.f("ix_edges_dst_id"))

    op.drop_table("edges")
    with op.batch_alter_table("nodes", schema=None) as batch_op:
        batch_op.drop_index("ix_nodes_place")
        batch_op.drop_index(batch_op.f("ix_nodes_perf_ref"))
        batch_op.drop_index(batch_op.f("ix_nodes_name_key"))
        batch_op.drop_index(batch_op.f("ix_nodes_kind"))
        batch_op.drop_index("ix_nodes_device_type")

    op.drop_table("nodes")
    with op.batch_alter_table("tag_sightings", schema=None) as batch_op:
        batch_op.drop_index("ix_tag_sightings_tag_time")

    op.drop_table("tag_sightings")
    with op.batch_alter_table("performance_artefacts", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_performance_artefacts_sha256"))

    op.drop_table("performance_artefacts")
    op.drop_table("device_types")
