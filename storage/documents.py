"""The read path of ``GET /nodes/{id}`` and ``GET /nodes/{id}/lom``: one indexed probe.

Viewers poll these two, so they skip the ORM session.  For a SQLite file a
read-only connection answers on the event loop (``storage.sqlite_loop``);
any other database reads in a worker thread through the request-style
session.  bench/lom_read.py measures it.
"""

from __future__ import annotations

from dataclasses import dataclass

from anyio import to_thread

from lom.errors import NotFound
from storage import nodes, rows
from storage.db import Database
from storage.sqlite_loop import LoopConnection, sqlite_path, stored_datetime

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
        path = sqlite_path(database)
        return DocumentReader(database) if path is None else SqliteDocumentReader(database, path)


class SqliteDocumentReader(DocumentReader):
    """Reads through a read-only connection of its own, on the event loop."""

    def __init__(self, database: Database, path: str) -> None:
        super().__init__(database)
        self.connection = LoopConnection(path)

    async def get(self, node_id: str) -> Document:
        found = self.connection.get().execute(_SQLITE_BY_ID, (node_id,)).fetchone()
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        body, offset, revision, created = found
        return Document(bytes(body), offset, nodes.etag(revision, stored_datetime(created)))

    def close(self) -> None:
        self.connection.close()
