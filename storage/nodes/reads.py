"""Reading nodes: documents, lists, history, and the facts about other nodes that checks need."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import (
    ColumnElement,
    bindparam,
    false,
    func,
    or_,
    select,
)
from sqlalchemy.orm import Session

from lom.access import Reach
from lom.errors import (
    NotFound,
)
from lom.lom import MODEL_PATHS
from lom.node import (
    HistoryEntry,
    HistoryPage,
    NodePage,
    NodeSummary,
)
from lom.pages import decode_cursor, decode_int_cursor, encode_cursor
from storage import orm
from storage.nodes import rows
from storage.nodes.current import CURRENT_VALUES, Current, overlay
from storage.nodes.stored import etag, pk_of


@dataclass(frozen=True, slots=True)
class NodeFilters:
    device_type: str | None = None
    device_type_version: str | None = None
    kind: str | None = None
    site: str | None = None
    building: str | None = None
    floor: str | None = None
    room: str | None = None
    name_prefix: str | None = None
    reach: Reach | None = None
    """Only nodes with one of these id prefixes or in one of these sites (a limited token)."""


@dataclass(frozen=True, slots=True)
class Document:
    """A node's document as it is stored and served: its JSON, where its LOM starts in it,
    and its ETag."""

    id: str
    body: bytes
    lom_offset: int
    etag: str

    @property
    def lom(self) -> bytes:
        return rows.lom_slice(self.body, self.lom_offset)


DOCUMENTS = select(
    orm.Node.id,
    orm.Node.document,
    orm.Node.lom_offset,
    orm.NodeVersion.revision,
    orm.Node.created_at,
    orm.NodeVersion.updated_at,
    CURRENT_VALUES,
).select_from(orm.VERSIONED)
"""The one read of node documents, its columns in :func:`document_of`'s order.  Sessions run
it here; the event loop's readers (:mod:`storage.runtime.loop`) compile it once for their
own connections, so every path reads a document alike, current values and all."""
BY_ID = DOCUMENTS.where(orm.Node.id == bindparam("node_id"))
"""One node's document (``node_id``): one index probe."""


def document_of(
    node_id: str,
    body: bytes,
    lom_offset: int,
    revision: int,
    created_at: datetime,
    updated_at: datetime,
    current: Current | str | None,
) -> Document:
    """A :data:`DOCUMENTS` row as a :class:`Document` (its times already datetimes), with
    the current values laid over a cached document that is behind them."""
    if current is not None:
        body, lom_offset = overlay(body, revision, updated_at, current)
    return Document(node_id, bytes(body), lom_offset, etag(revision, created_at))


def no_node(node_id: str) -> NotFound:
    return NotFound(f"no node {node_id!r}", loc=("id",))


def document(session: Session, node_id: str) -> Document:
    """The node's document."""
    row = session.execute(BY_ID, {"node_id": node_id}).one_or_none()
    if row is None:
        raise no_node(node_id)
    return document_of(*row)


def documents(session: Session, node_ids: Iterable[str]) -> list[Document]:
    """The named nodes' documents, by id (those that exist)."""
    wanted = sorted(set(node_ids))
    if not wanted:
        return []
    found = session.execute(DOCUMENTS.where(orm.Node.id.in_(wanted)).order_by(orm.Node.id))
    return [document_of(*row) for row in found]


def site_documents(session: Session, site: str) -> list[Document]:
    """Every node of ``site`` with its document, by id."""
    found = session.execute(DOCUMENTS.where(orm.Node.site == site).order_by(orm.Node.id))
    return [document_of(*row) for row in found]


def reaches(reach: Reach) -> ColumnElement[bool]:
    """Whether a node row is within ``reach``: by id prefix or by site."""
    prefixes, sites = reach
    return or_(
        false(),
        *(orm.Node.id.startswith(p, autoescape=True) for p in prefixes),
        *([orm.Node.site.in_(sites)] if sites else []),
    )


def site_of(session: Session, node_id: str) -> str | None:
    """The node's site (None: it has none, or there is no such node)."""
    return session.scalar(select(orm.Node.site).where(orm.Node.id == node_id))


def list_nodes(
    session: Session, filters: NodeFilters, *, limit: int, cursor: str | None
) -> NodePage:
    """One page of nodes ordered by id; ``next_cursor`` continues after it."""
    node, version = orm.Node, orm.NodeVersion
    query = select(
        node.id,
        node.neuron_id,
        node.name,
        node.kind,
        node.device_type,
        node.device_type_version,
        node.site,
        node.building,
        node.floor,
        node.room,
        node.x,
        node.y,
        node.z,
        node.in_service,
        version.revision,
        version.updated_at,
    ).select_from(orm.VERSIONED)
    for column, value in (
        (node.device_type, filters.device_type),
        (node.device_type_version, filters.device_type_version),
        (node.kind, filters.kind),
        (node.site, filters.site),
        (node.building, filters.building),
        (node.floor, filters.floor),
        (node.room, filters.room),
    ):
        if value is not None:
            query = query.where(column == value)
    if filters.reach is not None:
        query = query.where(reaches(filters.reach))
    if filters.name_prefix:
        low = rows.name_key(filters.name_prefix)
        query = query.where(node.name_key >= low, node.name_key < low + "\U0010ffff")
    if cursor is not None:
        query = query.where(node.id > decode_cursor(cursor))
    found = session.execute(query.order_by(node.id).limit(limit + 1)).all()
    items = [
        NodeSummary.model_validate(
            {
                "id": r.id,
                "neuron_id": r.neuron_id,
                "name": r.name,
                "kind": r.kind,
                "device_type": r.device_type,
                "device_type_version": r.device_type_version,
                "location": {
                    "site": r.site,
                    "building": r.building,
                    "floor": r.floor,
                    "room": r.room,
                    "x": r.x,
                    "y": r.y,
                    "z": r.z,
                },
                "in_service": r.in_service,
                "revision": r.revision,
                "updated_at": r.updated_at,
            }
        )
        for r in found[:limit]
    ]
    more = len(found) > limit
    return NodePage(items=items, next_cursor=encode_cursor(items[-1].id) if more else None)


def history(
    session: Session,
    node_id: str,
    *,
    cursor: str | None,
    limit: int,
    since: datetime | None = None,
    until: datetime | None = None,
) -> HistoryPage:
    """History entries oldest first, a page at a time; made in ``[since, until)`` if given."""
    query = select(orm.HistoryEntry).where(orm.HistoryEntry.node_pk == pk_of(session, node_id))
    if since is not None:
        query = query.where(orm.HistoryEntry.at >= since)
    if until is not None:
        query = query.where(orm.HistoryEntry.at < until)
    if cursor is not None:
        query = query.where(orm.HistoryEntry.revision > decode_int_cursor(cursor))
    found = session.scalars(query.order_by(orm.HistoryEntry.revision).limit(limit + 1)).all()
    entries = [
        HistoryEntry(revision=h.revision, at=h.at, model=h.model, change=h.change)
        for h in found[:limit]
    ]
    more = len(found) > limit
    last = str(entries[-1].revision) if more else None
    return HistoryPage(items=entries, next_cursor=None if last is None else encode_cursor(last))


def get_model(session: Session, node_id: str, path: str) -> tuple[dict[str, Any], str]:
    found = document(session, node_id)
    return json.loads(found.body)["lom"][MODEL_PATHS[path]], found.etag


def referring_nodes(session: Session, node_id: str) -> set[str]:
    """Ids of other nodes whose edges or connections point at ``node_id``."""
    by_edge = (
        select(orm.Node.id)
        .join(orm.Edge, orm.Edge.src_pk == orm.Node.pk)
        .where(orm.Edge.dst_id == node_id)
    )
    by_link = (
        select(orm.Node.id)
        .join(orm.Connection, orm.Connection.node_pk == orm.Node.pk)
        .where(orm.Connection.target_node == node_id)
    )
    return (set(session.scalars(by_edge)) | set(session.scalars(by_link))) - {node_id}


def existing_ids(session: Session, node_ids: Iterable[str], *, share: bool = False) -> set[str]:
    """Which of ``node_ids`` are stored nodes.

    With ``share`` their rows are locked FOR SHARE until the transaction
    ends, so a node this write points at cannot be deleted, or have its
    variables changed, before it commits (PostgreSQL; SQLite's writers take
    turns anyway).
    """
    found: set[str] = set()
    for chunk in rows.chunks(sorted(set(node_ids))):
        query = select(orm.Node.id).where(orm.Node.id.in_(chunk)).order_by(orm.Node.id)
        if share:
            query = query.with_for_update(read=True)
        found.update(session.scalars(query))
    return found


def variable_kinds(
    session: Session, node_ids: Iterable[str]
) -> dict[tuple[str, str], tuple[str, str]]:
    """(node id, variable) -> (direction, type) for every variable of those stored nodes."""
    out: dict[tuple[str, str], tuple[str, str]] = {}
    for chunk in rows.chunks(sorted(set(node_ids))):
        found = session.execute(
            select(
                orm.Node.id,
                orm.NetworkVariable.name,
                orm.NetworkVariable.direction,
                orm.NetworkVariable.type,
            )
            .join(orm.Node, orm.Node.pk == orm.NetworkVariable.node_pk)
            .where(orm.Node.id.in_(chunk))
        )
        out.update({(n, v): (d, t) for n, v, d, t in found})
    return out


def incoming_connections(
    session: Session, node_ids: Iterable[str]
) -> list[tuple[str, str, str, str]]:
    """(source node, target node, target variable, source type) of every connection that
    another node has into one of ``node_ids``."""
    out: list[tuple[str, str, str, str]] = []
    for chunk in rows.chunks(sorted(set(node_ids))):
        out += [
            (source, target, name, source_type)
            for source, target, name, source_type in session.execute(
                select(
                    orm.Node.id,
                    orm.Connection.target_node,
                    orm.Connection.target_nv,
                    orm.NetworkVariable.type,
                )
                .join(
                    orm.NetworkVariable,
                    (orm.NetworkVariable.node_pk == orm.Connection.node_pk)
                    & (orm.NetworkVariable.name == orm.Connection.source_nv),
                )
                .join(orm.Node, orm.Node.pk == orm.Connection.node_pk)
                .where(
                    orm.Connection.target_node.in_(chunk), orm.Node.id != orm.Connection.target_node
                )
            )
        ]
    return out


def count(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(orm.Node)) or 0)
