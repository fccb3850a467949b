"""The read path of ``GET /nodes/{id}`` and ``GET /nodes/{id}/lom``: one indexed probe.

Viewers poll these two, so they skip the ORM session.  For a SQLite file a
read-only connection answers on the event loop (``storage.runtime.loop.sqlite_loop``).
PostgreSQL answers on the event loop too, through a small pool of async
psycopg connections in autocommit: one statement and one round trip a read,
where a session would add BEGIN and ROLLBACK and a worker thread's hand-off.
Any other database reads in a worker thread through the request-style
session.  bench/lom_read.py and bench/scale.py measure it.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

import psycopg
from anyio import to_thread
from psycopg_pool import AsyncConnectionPool

from lom.errors import Unavailable
from storage import nodes
from storage.db import Database
from storage.nodes import Document
from storage.runtime.loop.sqlite_loop import LoopConnection, loop_sql, stored_datetime

_SQLITE_BY_ID = loop_sql(nodes.BY_ID)


class DocumentSource(Protocol):
    """Where ``GET /nodes/{id}`` reads a node's document: each answers as
    :func:`storage.nodes.document` does in a session, NotFound and all."""

    async def get(self, node_id: str) -> Document: ...

    def close(self) -> None: ...

    async def aclose(self) -> None: ...


class SessionDocumentReader:
    """:class:`DocumentSource` through the database's read transactions, in a worker thread."""

    def __init__(self, database: Database) -> None:
        self.database = database

    async def get(self, node_id: str) -> Document:
        return await to_thread.run_sync(self._get, node_id)

    def _get(self, node_id: str) -> Document:
        with self.database.read() as session:
            return nodes.document(session, node_id)

    def close(self) -> None:
        return None

    async def aclose(self) -> None:
        self.close()


class PostgresDocumentReader:
    """:class:`DocumentSource` on the event loop, through ``size`` async connections of its own."""

    def __init__(self, database: Database, size: int) -> None:
        self.by_id = str(nodes.BY_ID.compile(dialect=database.engine.dialect))
        """The document read, compiled once for the database's psycopg."""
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
            raise nodes.no_node(node_id)
        return nodes.document_of(*found)

    def close(self) -> None:
        return None

    async def aclose(self) -> None:
        if self._open:
            await self.pool.close()


class SqliteDocumentReader:
    """:class:`DocumentSource` through a read-only connection of its own, on the event loop."""

    def __init__(self, path: str) -> None:
        self.connection = LoopConnection(path)

    async def get(self, node_id: str) -> Document:
        found = self.connection.get().execute(_SQLITE_BY_ID, {"node_id": node_id}).fetchone()
        if found is None:
            raise nodes.no_node(node_id)
        node, body, offset, revision, created, updated, current = found
        return nodes.document_of(
            node,
            body,
            offset,
            revision,
            stored_datetime(created),
            stored_datetime(updated),
            current,
        )

    def close(self) -> None:
        self.connection.close()

    async def aclose(self) -> None:
        self.close()
