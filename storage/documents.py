"""The read path of ``GET /nodes/{id}`` and ``GET /nodes/{id}/lom``: one indexed probe.

Viewers poll these two, so they skip the ORM session.  For a SQLite file a
read-only connection answers on the event loop (``storage.sqlite_loop``).
PostgreSQL answers on the event loop too, through a small pool of async
psycopg connections in autocommit: one statement and one round trip a read,
where a session would add BEGIN and ROLLBACK and a worker thread's hand-off.
Any other database reads in a worker thread through the request-style
session.  bench/lom_read.py and bench/scale.py measure it.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import psycopg
from anyio import to_thread
from psycopg_pool import AsyncConnectionPool

from lom.errors import NotFound, Unavailable
from storage import nodes, rows
from storage.db import Database
from storage.sqlite_loop import LoopConnection, loop_sql, stored_datetime

_SQLITE_BY_ID = loop_sql(nodes.CACHED)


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

    async def aclose(self) -> None:
        self.close()


class PostgresDocumentReader(DocumentReader):
    """Reads on the event loop through ``size`` async connections of its own."""

    def __init__(self, database: Database, size: int) -> None:
        super().__init__(database)
        self.by_id = str(nodes.CACHED.compile(dialect=database.engine.dialect))
        """The cached-document read, compiled once for the database's psycopg."""
        url = database.engine.url.set(drivername="postgresql")
        self.pool = AsyncConnectionPool(
            url.render_as_string(hide_password=False),
            min_size=size,
            max_size=size,
            open=False,
            kwargs={"autocommit": True},
        )
        self._opening = asyncio.Lock()
        self._open = False

    async def get(self, node_id: str) -> Document:
        if not self._open:
            async with self._opening:
                if not self._open:
                    await self.pool.open(wait=True)
                    self._open = True
        try:
            async with self.pool.connection() as connection:
                cursor = await connection.execute(self.by_id, {"node_id": node_id})
                found = await cursor.fetchone()
        except psycopg.OperationalError as exc:  # the database is away or the pool exhausted
            raise Unavailable("the database cannot be read now") from exc
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        body, offset, revision, created = found
        return Document(bytes(body), offset, nodes.etag(revision, created))

    async def aclose(self) -> None:
        if self._open:
            await self.pool.close()


class SqliteDocumentReader(DocumentReader):
    """Reads through a read-only connection of its own, on the event loop."""

    def __init__(self, database: Database, path: str) -> None:
        super().__init__(database)
        self.connection = LoopConnection(path)

    async def get(self, node_id: str) -> Document:
        found = self.connection.get().execute(_SQLITE_BY_ID, {"node_id": node_id}).fetchone()
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        body, offset, revision, created = found
        return Document(bytes(body), offset, nodes.etag(revision, stored_datetime(created)))

    def close(self) -> None:
        self.connection.close()
