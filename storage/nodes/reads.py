"""Reading nodes: documents, lists, history, and the facts about other nodes that checks need."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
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
from storage import orm, rows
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


def get_document(session: Session, node_id: str) -> tuple[bytes, str]:
    """The node's JSON document and its ETag, in one index probe."""
    row = session.execute(
        select(orm.Node.document, orm.Node.revision, orm.Node.created_at).where(
            orm.Node.id == node_id
        )
    ).one_or_none()
    if row is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return row.document, etag(row.revision, row.created_at)


CACHED = select(
    orm.Node.document, orm.Node.lom_offset, orm.Node.revision, orm.Node.created_at
).where(orm.Node.id == bindparam("node_id"))
"""The one statement that reads a node's cached document (``node_id``): by sessions here,
and compiled for the event loop's own connections in :mod:`storage.documents`."""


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


def get_cached(session: Session, node_id: str) -> tuple[bytes, int, str]:
    """The cached document, where its LOM starts, and its ETag."""
    row = session.execute(CACHED, {"node_id": node_id}).one_or_none()
    if row is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return row.document, row.lom_offset, etag(row.revision, row.created_at)


def list_nodes(
    session: Session, filters: NodeFilters, *, limit: int, cursor: str | None
) -> NodePage:
    """One page of nodes ordered by id; ``next_cursor`` continues after it."""
    node = orm.Node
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
        node.revision,
        node.updated_at,
    )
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


def history(session: Session, node_id: str, *, cursor: str | None, limit: int) -> HistoryPage:
    """History entries oldest first, a page at a time."""
    query = select(orm.HistoryEntry).where(orm.HistoryEntry.node_pk == pk_of(session, node_id))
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
    document, tag = get_document(session, node_id)
    return json.loads(document)["lom"][MODEL_PATHS[path]], tag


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
