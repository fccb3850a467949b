"""node files referenced without the API prefix: ``nodes/{id}/files/{n}``, not ``/api/v1/...``

Mesh and floor-plan representations held the server's own URL path of the
file, so moving the API would have broken every stored model.  They now hold
a reference relative to the API's root (lom.files.node_file_uri).  Rewritten
here: node documents, their localisation column, and device-type templates.
History entries stay as they were written.  Downgrade writes the old form.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-17 18:30:00
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

OLD = "/api/v1/"
"""The prefix as it was in 0011, frozen here: a migration says what the data was."""
NEW = ""
FILE = r"nodes/[^\"/?#]+/files/\d{1,5}"
"""A node-file reference after the prefix (lom.files.node_file_uri)."""

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql")
NODES = sa.table(
    "nodes",
    sa.column("pk", sa.Integer),
    sa.column("document", sa.LargeBinary),
    sa.column("localisation", JSON),
)
DEVICE_TYPES = sa.table(
    "device_types",
    sa.column("pk", sa.Integer),
    sa.column("template", JSON),
)


def _moved(localisation: Any, old: str, new: str) -> bool:
    """Rewrite the representations' node-file URIs in place; whether any changed."""
    pattern = re.compile(re.escape(old) + f"({FILE})")
    changed = False
    for representation in (localisation or {}).get("representations", []):
        uri = representation.get("uri")
        found = pattern.fullmatch(uri) if isinstance(uri, str) else None
        if found is not None:
            representation["uri"] = new + found[1]
            changed = True
    return changed


def _rewrite(old: str, new: str) -> None:
    bind = op.get_bind()
    # the cached document is compact JSON: a URI is a whole string, quotes and all
    quoted = re.compile(b'"' + re.escape(old.encode()) + b"(" + FILE.encode() + b')"')
    for pk, document, localisation in bind.execute(
        sa.select(NODES.c.pk, NODES.c.document, NODES.c.localisation)
    ).all():
        if not _moved(localisation, old, new):
            continue
        body = quoted.sub(lambda m: b'"' + new.encode() + m[1] + b'"', bytes(document))
        bind.execute(
            sa.update(NODES)
            .where(NODES.c.pk == pk)
            .values(document=body, localisation=localisation)
        )
    for pk, template in bind.execute(sa.select(DEVICE_TYPES.c.pk, DEVICE_TYPES.c.template)).all():
        if isinstance(template, dict) and _moved(template.get("localisation"), old, new):
            bind.execute(
                sa.update(DEVICE_TYPES).where(DEVICE_TYPES.c.pk == pk).values(template=template)
            )


def upgrade() -> None:
    _rewrite(OLD, NEW)


def downgrade() -> None:
    _rewrite(NEW, OLD)
