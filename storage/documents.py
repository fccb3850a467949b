"""The read path of ``GET /nodes/{id}`` and ``GET /nodes/{id}/lom``: one indexed probe.

Viewers poll these two, so they skip the ORM session.  For a SQLite file a
dedicated read-only connection in autocommit mode answers in microseconds
(each SELECT is its own snapshot under WAL, so it sees the latest commit of
any process); that is less than handing the call to a worker thread would
cost, so it runs on the event loop.  Any other database reads in a worker
thread through the request-style session.  bench/lom_read.py measures it.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from anyio import to_thread

from lom.errors import NotFound
from storage import nodes, rows
from storage.db import Database

_SQLITE_BY_ID = "SELECT document, lom_offset, revision, created_at FROM nodes WHERE id = ?"


@dataclass(frozen=True, slots=True)
class Document:
    body: bytes
    lom_offset: int
    etag: str

    @property
    def lom(self) -> bytes:
        return rows.lom_slice(self.body, self.lom_offset)


class DocumentReader:
    """Reads cached node documents through the database's read transactions."""

    def __init__(self, database: Database) -> None:
        self.database = database

    async def get(self, node_id: str) -> Document:
        return await to_thread.run_sync(self._get, node_id)

    def _get(self, node_id: str) -> Document:
        with self.database.read() as session:
            body, offset, tag = nodes.get_cached(session, node_id)
        return Document(body, offset, tag)

    def close(self) -> None:
        return None

    @staticmethod
    def for_database(database: Database) -> DocumentReader:
        url = database.engine.url
        if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
            return SqliteDocumentReader(database, str(url.database))
        return DocumentReader(database)


class SqliteDocumentReader(DocumentReader):
    """A read-only connection of its own, used only from the event loop's thread."""

    def __init__(self, database: Database, path: str) -> None:
        super().__init__(database)
        self.path = path
        self._connection: sqlite3.Connection | None = None

    async def get(self, node_id: str) -> Document:
        if self._connection is None:
            self._connection = sqlite3.connect(
                Path(self.path).resolve().as_uri() + "?mode=ro",
                uri=True,
                isolation_level=None,
                check_same_thread=False,
            )
        found = self._connection.execute(_SQLITE_BY_ID, (node_id,)).fetchone()
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        body, offset, revision, created = found
        stamp = datetime.fromisoformat(created).replace(tzinfo=UTC)
        return Document(bytes(body), offset, nodes.etag(revision, stamp))

    def close(self) -> None:
        if self._connection is not None:
            self._connection.close()
            self._connection = None
