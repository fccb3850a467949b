"""What posing a robot needs from the store: the site's nodes, their versions and documents.

A robot is the nodes of one site whose localisation models form a tree (a
node's pose names its parent).  A viewer polls its scene many times a
second, so the versions come first and alone: when they have not moved,
the answer is a 304 and no document is read.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Protocol

from sqlalchemy import bindparam, func, select
from sqlalchemy.orm import Session

from lom.errors import NotFound
from storage import files, nodes, orm
from storage.files.blobs import BlobStore
from storage.nodes import Document
from storage.runtime.loop.sqlite_loop import LoopConnection, loop_sql, stored_datetime

# The statements, spelled once; the session runs them as they are, the event loop's
# connection compiled for sqlite3 (storage.runtime.loop.sqlite_loop.loop_sql).
_VERSIONS = (
    select(orm.Node.id, orm.NodeVersion.revision, orm.Node.created_at, orm.NodeFile.sha256)
    .select_from(orm.VERSIONED)
    .outerjoin(orm.NodeFile, orm.NodeFile.node_pk == orm.Node.pk)
    .where(orm.Node.site == bindparam("site"))
    .order_by(orm.Node.id, orm.NodeFile.idx)
)
_FILE_COLUMNS = (
    orm.NodeFile.idx,
    orm.NodeFile.name,
    orm.NodeFile.media_type,
    orm.NodeFile.sha256,
    orm.NodeFile.size,
    orm.NodeFile.created_at,
)
_FILES_OF = (
    select(orm.Node.id, *_FILE_COLUMNS)
    .join(orm.NodeFile, orm.NodeFile.node_pk == orm.Node.pk)
    .where(orm.Node.site == bindparam("site"))
)


def versions(session: Session, site: str) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(node id, ETag, sha256 of each file)`` of every node of ``site``, by id.

    Files are versioned apart from their node (writing one does not bump the
    node's revision), so a validator of the robot's look needs both.
    """
    found = session.execute(_VERSIONS, {"site": site})
    return _grouped((i, nodes.etag(r, c), d) for i, r, c, d in found)


def _grouped(
    rows: Iterable[tuple[str, str, str | None]],
) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(node id, ETag, file digest or None)`` rows, one per file, as one entry per node."""
    out: dict[str, tuple[str, list[str]]] = {}
    for node_id, tag, digest in rows:
        _, digests = out.setdefault(node_id, (tag, []))
        if digest is not None:
            digests.append(digest)
    return [(node_id, tag, tuple(digests)) for node_id, (tag, digests) in out.items()]


def files_of(session: Session, site: str) -> dict[tuple[str, int], FileColumns]:
    """The stored files of the site's nodes, by (node id, index): one query for a scene."""
    found = session.execute(_FILES_OF, {"site": site})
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


class SiteStore(Protocol):
    """The reads posing makes, whether through a session or a connection of the event loop."""

    def versions(self, site: str) -> list[tuple[str, str, tuple[str, ...]]]: ...

    def documents(self, node_ids: list[str]) -> list[Document]:
        """The named nodes' documents (the ones a caller has not parsed yet), by id."""
        ...

    def member(self, node_id: str) -> Document: ...

    def files_of(self, site: str) -> dict[tuple[str, int], FileColumns]: ...

    def file(self, node_id: str, index: int) -> files.Stored: ...

    def content(self, stored: files.Stored) -> bytes: ...


@dataclass(frozen=True, slots=True)
class SessionStore:
    """:class:`SiteStore` through the request's session (any database)."""

    session: Session
    blobs: BlobStore

    def versions(self, site: str) -> list[tuple[str, str, tuple[str, ...]]]:
        return versions(self.session, site)

    def documents(self, node_ids: list[str]) -> list[Document]:
        return nodes.documents(self.session, node_ids)

    def member(self, node_id: str) -> Document:
        return nodes.document(self.session, node_id)

    def files_of(self, site: str) -> dict[tuple[str, int], FileColumns]:
        return files_of(self.session, site)

    def file(self, node_id: str, index: int) -> files.Stored:
        return files.get(self.session, node_id, index)

    def content(self, stored: files.Stored) -> bytes:
        return b"".join(files.read(self.session, self.blobs, stored, 0, stored.size))


_IDS = select(func.json_each(bindparam("ids")).table_valued("value").c.value)
"""The ids of a JSON array (``ids``): SQLite's one statement for any number of them."""
_LOOP_VERSIONS = loop_sql(_VERSIONS)
_LOOP_DOCUMENTS = loop_sql(nodes.DOCUMENTS.where(orm.Node.id.in_(_IDS)).order_by(orm.Node.id))
_LOOP_FILES = loop_sql(_FILES_OF)
_LOOP_FILE = loop_sql(
    select(*_FILE_COLUMNS)
    .select_from(orm.Node)
    .join(orm.NodeFile, orm.NodeFile.node_pk == orm.Node.pk)
    .where(orm.Node.id == bindparam("node_id"), orm.NodeFile.idx == bindparam("index"))
)
_LOOP_CHUNKS = loop_sql(
    select(orm.BlobChunk.data)
    .where(orm.BlobChunk.sha256 == bindparam("sha256"))
    .order_by(orm.BlobChunk.seq)
)


class SqliteSiteStore:
    """:class:`SiteStore` through a read-only connection of the event loop (a SQLite file)."""

    def __init__(self, path: str) -> None:
        self.connection = LoopConnection(path)

    def versions(self, site: str) -> list[tuple[str, str, tuple[str, ...]]]:
        rows = self.connection.get().execute(_LOOP_VERSIONS, {"site": site})
        return _grouped((i, nodes.etag(r, stored_datetime(c)), d) for i, r, c, d in rows)

    def documents(self, node_ids: list[str]) -> list[Document]:
        if not node_ids:
            return []
        found = self.connection.get().execute(_LOOP_DOCUMENTS, {"ids": json.dumps(node_ids)})
        return [
            nodes.document_of(i, b, o, r, stored_datetime(c), stored_datetime(u), v)
            for i, b, o, r, c, u, v in found
        ]

    def member(self, node_id: str) -> Document:
        found = self.documents([node_id])
        if not found:
            raise nodes.no_node(node_id)
        return found[0]

    def files_of(self, site: str) -> dict[tuple[str, int], FileColumns]:
        out = {}
        for node_id, idx, name, media, digest, size, created in self.connection.get().execute(
            _LOOP_FILES, {"site": site}
        ):
            out[(node_id, idx)] = FileColumns(
                node_id, idx, name, media, digest, size, stored_datetime(created)
            )
        return out

    def file(self, node_id: str, index: int) -> files.Stored:
        row = (
            self.connection.get()
            .execute(_LOOP_FILE, {"node_id": node_id, "index": index})
            .fetchone()
        )
        if row is None:
            raise NotFound(f"node {node_id!r} has no file {index}", loc=("index",))
        idx, name, media, digest, size, created = row
        return files.Stored(
            files.info(node_id, idx, name, media, digest, size, stored_datetime(created))
        )

    def content(self, stored: files.Stored) -> bytes:
        rows = self.connection.get().execute(_LOOP_CHUNKS, {"sha256": stored.info.sha256})
        return b"".join(bytes(data) for (data,) in rows)

    def close(self) -> None:
        self.connection.close()
