"""What posing a robot needs from the store: the site's nodes, their versions and documents.

A robot is the nodes of one site whose localisation models form a tree (a
node's pose names its parent).  A viewer polls its scene many times a
second, so the versions come first and alone: when they have not moved,
the answer is a 304 and no document is read.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from storage import nodes, orm


@dataclass(frozen=True, slots=True)
class Member:
    id: str
    etag: str
    document: bytes


def versions(session: Session, site: str) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(node id, ETag, sha256 of each file)`` of every node of ``site``, by id.

    Files are versioned apart from their node (writing one does not bump the
    node's revision), so a validator of the robot's look needs both.
    """
    found = session.execute(
        select(orm.Node.id, orm.Node.revision, orm.Node.created_at, orm.NodeFile.sha256)
        .outerjoin(orm.NodeFile, orm.NodeFile.node_pk == orm.Node.pk)
        .where(orm.Node.site == site)
        .order_by(orm.Node.id, orm.NodeFile.idx)
    )
    out: dict[str, tuple[str, list[str]]] = {}
    for node_id, revision, created, digest in found:
        _, digests = out.setdefault(node_id, (nodes.etag(revision, created), []))
        if digest is not None:
            digests.append(digest)
    return [(node_id, tag, tuple(digests)) for node_id, (tag, digests) in out.items()]


def members(session: Session, site: str) -> list[Member]:
    """Every node of ``site`` with its document, by id."""
    found = session.execute(
        select(orm.Node.id, orm.Node.revision, orm.Node.created_at, orm.Node.document)
        .where(orm.Node.site == site)
        .order_by(orm.Node.id)
    )
    return [Member(i, nodes.etag(r, c), bytes(d)) for i, r, c, d in found]


def documents(session: Session, node_ids: list[str]) -> list[Member]:
    """The named nodes with their documents (the ones a caller has not parsed yet)."""
    if not node_ids:
        return []
    found = session.execute(
        select(orm.Node.id, orm.Node.revision, orm.Node.created_at, orm.Node.document).where(
            orm.Node.id.in_(node_ids)
        )
    )
    return [Member(i, nodes.etag(r, c), bytes(d)) for i, r, c, d in found]


def member(session: Session, node_id: str) -> Member:
    body, tag = nodes.get_document(session, node_id)
    return Member(node_id, tag, body)


def files_of(session: Session, site: str) -> dict[tuple[str, int], FileColumns]:
    """The stored files of the site's nodes, by (node id, index): one query for a scene."""
    found = session.execute(
        select(
            orm.Node.id,
            orm.NodeFile.idx,
            orm.NodeFile.name,
            orm.NodeFile.media_type,
            orm.NodeFile.sha256,
            orm.NodeFile.size,
            orm.NodeFile.created_at,
        )
        .join(orm.NodeFile, orm.NodeFile.node_pk == orm.Node.pk)
        .where(orm.Node.site == site)
    )
    return {(row[0], row[1]): FileColumns(*row) for row in found}


@dataclass(frozen=True, slots=True)
class FileColumns:
    node: str
    index: int
    name: str
    media_type: str
    sha256: str
    size: int
    created_at: datetime
