"""A node's stored row as writes see it: reading it, locking it, and the preconditions on it."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import (
    Row,
    Select,
    select,
)
from sqlalchemy.orm import Session

from lom.errors import (
    Invalid,
    NotFound,
    PreconditionFailed,
)
from lom.node import (
    SERVER_FIELDS,
)
from storage import orm
from storage.nodes import rows
from storage.nodes.current import CURRENT_VALUES, overlay

ANY = "*"


@dataclass(frozen=True, slots=True)
class Stored:
    """The few columns a write needs from the row it replaces."""

    pk: int
    id: str
    revision: int
    created_at: datetime
    document: bytes

    @property
    def etag(self) -> str:
        return etag(self.revision, self.created_at)

    def doc(self) -> dict[str, Any]:
        return dict(json.loads(self.document))


def etag(revision: int, created_at: datetime) -> str:
    """Opaque strong validator: a node deleted and made again never repeats one."""
    return f"{revision}.{int(created_at.timestamp() * 1000):x}"


def lock_for_write(session: Session, node_id: str, if_match: frozenset[str] | None) -> Stored:
    """Lock the node a request writes; with If-Match, a missing node fails the precondition."""
    try:
        stored = lock(session, node_id)
    except NotFound:
        if if_match is None:
            raise
        raise PreconditionFailed(
            f"If-Match was given but there is no node {node_id!r}", loc=("If-Match",), part="header"
        ) from None
    return stored


def find(session: Session, node_id: str) -> Stored:
    """The node's row (not locked)."""
    return _stored(session, node_id)


def pk_of(session: Session, node_id: str) -> int:
    """The node's primary key alone: for callers that need no document."""
    pk = session.scalar(select(orm.Node.pk).where(orm.Node.id == node_id))
    if pk is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return int(pk)


def lock(session: Session, node_id: str) -> Stored:
    """The node's row and version, locked until the transaction ends.

    FOR NO KEY UPDATE, as PostgreSQL's own update of a row's other columns takes: it
    holds off every other writer of the node, and lets a batch of values that holds the
    version's lock check a new series' key against the row.  FOR UPDATE would hold that
    check off while this waits for the version: a deadlock."""
    return _stored(session, node_id, for_update=True)


def lock_many(session: Session, node_ids: Iterable[str]) -> dict[str, Stored]:
    """The rows of those of ``node_ids`` that exist, by id, each locked as :func:`lock` locks.

    They are locked in id order, as every writer of several nodes does, so two
    such writers wait for each other instead of deadlocking.
    """
    found: dict[str, Stored] = {}
    for chunk in rows.chunks(sorted(set(node_ids))):
        query = (
            _select_stored()
            .where(orm.Node.id.in_(chunk))
            .order_by(orm.Node.id)
            .with_for_update(key_share=True)
        )
        found.update((row.id, _as_stored(row)) for row in session.execute(query))
    return found


def _select_stored() -> Select[int, str, int, datetime, bytes, datetime, Any]:
    return select(
        orm.Node.pk,
        orm.Node.id,
        orm.NodeVersion.revision,
        orm.Node.created_at,
        orm.Node.document,
        orm.NodeVersion.updated_at,
        CURRENT_VALUES,
    ).select_from(orm.VERSIONED)


def _stored(session: Session, node_id: str, *, for_update: bool = False) -> Stored:
    query = _select_stored().where(orm.Node.id == node_id)
    if for_update:
        query = query.with_for_update(key_share=True)  # as lock() tells
    row = session.execute(query).one_or_none()
    if row is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return _as_stored(row)


def _as_stored(row: Row[int, str, int, datetime, bytes, datetime, Any]) -> Stored:
    """The row, its document as of its current values: a write edits what a read shows."""
    pk, node_id, revision, created_at, document, updated_at, current = row
    if current is not None:
        document, _ = overlay(document, revision, updated_at, current)
    return Stored(pk, node_id, revision, created_at, document)


def check_precondition(stored: Stored, if_match: frozenset[str] | None, body_revision: Any) -> None:
    if if_match is not None and ANY not in if_match and stored.etag not in if_match:
        raise PreconditionFailed(
            f'If-Match does not match the node\'s current ETag "{stored.etag}"',
            loc=("If-Match",),
            part="header",
        )
    if body_revision is not None and (
        isinstance(body_revision, bool) or not isinstance(body_revision, int)
    ):
        raise Invalid("revision must be an integer", loc=("revision",))
    if body_revision is not None and body_revision != stored.revision:
        raise PreconditionFailed(
            f"revision {body_revision} is stale; the node is at revision {stored.revision}",
            loc=("revision",),
        )


def editable(doc: dict[str, Any] | None) -> dict[str, Any]:
    assert doc is not None
    return {k: v for k, v in doc.items() if k not in SERVER_FIELDS}
