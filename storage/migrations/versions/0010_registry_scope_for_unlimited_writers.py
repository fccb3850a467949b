"""the registry scope: tokens that wrote the registry before it existed keep doing so

Device types, templates and performance artefacts were written with the
``write`` scope; they now need ``registry`` and a token limited to no nodes.
An unlimited ``write`` token could write them before and is given
``registry`` here, so no integrator's tooling breaks; a limited one could
not be given it usefully (the registry spans every node) and is left as is.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-17 05:40:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), "postgresql")
TOKENS = sa.table(
    "api_tokens",
    sa.column("id", sa.String(16)),
    sa.column("scopes", JSON),
    sa.column("node_prefixes", JSON),
    sa.column("sites", JSON),
)


def _rescope(grant: bool) -> None:
    bind = op.get_bind()
    rows = bind.execute(
        sa.select(TOKENS.c.id, TOKENS.c.scopes, TOKENS.c.node_prefixes, TOKENS.c.sites)
    )
    for token_id, scopes, prefixes, sites in rows.all():
        held = set(scopes)
        if grant and "write" in held and not prefixes and not sites:
            held.add("registry")
        if not grant:
            held.discard("registry")
            held = held or {"read"}  # a registry-only token reads, as it could before
        if held != set(scopes):
            bind.execute(
                sa.update(TOKENS).where(TOKENS.c.id == token_id).values(scopes=sorted(held))
            )


def upgrade() -> None:
    _rescope(grant=True)


def downgrade() -> None:
    _rescope(grant=False)
