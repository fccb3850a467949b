"""The read paths of node files: finding an entry, its bytes, and transfer slices.

A download first finds the entry (to answer validators and ranges), then
reads the bytes it needs.  The base class does both through the
request-style session in a worker thread; on a SQLite file with the
database blob backend, :class:`SqliteFileReads` answers them on the event
loop through a read-only connection, reading with ``substr`` only the bytes
asked for.  Large bodies stream through the base class either way.
bench/transfer.py measures the difference.  A slice is read only for the
caller that opened its session, on either path.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from datetime import datetime
from typing import Protocol

import orjson
from anyio import to_thread
from sqlalchemy import ColumnElement, and_, bindparam, func, literal_column, select

from lom.access import Principal
from lom.errors import NotFound
from lom.file_transfer import check_alive, slice_span
from storage import files, orm
from storage.db import Database
from storage.files import transfers
from storage.files.blobs import BlobStore, DatabaseBlobs
from storage.runtime.loop.sqlite_loop import LoopConnection, loop_sql, stored_datetime

Read = Callable[[files.Stored, int, int], Iterator[bytes]]
"""Bytes ``start`` to ``stop`` of a stored file, a chunk at a time."""


class FileSource(Protocol):
    """Where file downloads read: each answers as the files service and
    :func:`storage.files.transfers.read_slice` do in a session, errors and all."""

    async def find(self, node_id: str, index: int) -> files.Stored: ...

    async def read(self, stored: files.Stored, start: int, stop: int) -> bytes: ...

    async def slice(
        self, node_id: str, index: int, sid: str, n: int, now: datetime, *, caller: Principal
    ) -> tuple[bytes, dict[str, str]]: ...

    def reading(self) -> AbstractContextManager[Read]: ...

    def close(self) -> None: ...


class FileReads:
    """:class:`FileSource` through the database's read transactions, in a worker thread."""

    def __init__(self, database: Database, blobs: BlobStore) -> None:
        self.database = database
        self.blobs = blobs

    async def find(self, node_id: str, index: int) -> files.Stored:
        return await to_thread.run_sync(self._find, node_id, index)

    async def read(self, stored: files.Stored, start: int, stop: int) -> bytes:
        """Bytes ``start`` to ``stop`` at once: for a range small enough to hold."""
        if stored.content is not None:
            return stored.content[start:stop]
        return await to_thread.run_sync(self._read, stored, start, stop)

    async def slice(
        self, node_id: str, index: int, sid: str, n: int, now: datetime, *, caller: Principal
    ) -> tuple[bytes, dict[str, str]]:
        """Slice ``n`` of the send session ``caller`` opened, and the headers that place it."""
        return await to_thread.run_sync(self._slice, node_id, index, sid, n, now, caller)

    @contextmanager
    def reading(self) -> Iterator[Read]:
        """One read transaction for a streamed body (called from a worker thread)."""
        with self.database.read() as session:

            def read(stored: files.Stored, start: int, stop: int) -> Iterator[bytes]:
                return files.read(session, self.blobs, stored, start, stop)

            yield read

    def close(self) -> None:
        return None

    def _find(self, node_id: str, index: int) -> files.Stored:
        with self.database.read() as session:
            return files.get(session, node_id, index)

    def _read(self, stored: files.Stored, start: int, stop: int) -> bytes:
        with self.reading() as read:
            return b"".join(read(stored, start, stop))

    def _slice(
        self, node_id: str, index: int, sid: str, n: int, now: datetime, caller: Principal
    ) -> tuple[bytes, dict[str, str]]:
        with self.database.read() as session:
            return transfers.read_slice(
                session, self.blobs, node_id, index, sid, n, now, caller=caller
            )


_NODES, _FILES, _CHUNK = orm.Node.__table__, orm.NodeFile.__table__, orm.BlobChunk.__table__
_ENTRY = loop_sql(
    select(
        _FILES.c.name,
        _FILES.c.media_type,
        _FILES.c.sha256,
        _FILES.c.size,
        _FILES.c.created_at,
        _FILES.c.mesh,
    )
    .select_from(
        _NODES.outerjoin(
            _FILES, and_(_FILES.c.node_pk == _NODES.c.pk, _FILES.c.idx == bindparam("index"))
        )
    )
    .where(_NODES.c.id == bindparam("node_id"))
)
"""A row for a node (none: no node); its file's columns, null when it has no such file."""
_SLICE_COLUMNS = (
    "id",
    "token_id",
    "request",
    "status",
    "slice_size",
    "window",
    "acked_window",
    "next_slice",
    "rw_ptr",
    "rw_length",
    "receive_timeout_ms",
    "expires_at",
    "sha256",
)
_SESSION = loop_sql(transfers.session_probe(_SLICE_COLUMNS))
_SKIP: ColumnElement[int] = func.max(
    bindparam("start") - _CHUNK.c.seq * bindparam("size"), literal_column("0")
)
"""Where [start, stop) begins in a chunk (0: before it), of ``size`` bytes a chunk."""
_CHUNKS = loop_sql(
    select(
        _CHUNK.c.seq,
        func.substr(
            _CHUNK.c.data,
            _SKIP + literal_column("1"),
            func.min(bindparam("stop") - _CHUNK.c.seq * bindparam("size"), bindparam("size"))
            - _SKIP,
        ),
    )
    .where(
        _CHUNK.c.sha256 == bindparam("sha256"),
        _CHUNK.c.seq.between(bindparam("first"), bindparam("last")),
    )
    .order_by(_CHUNK.c.seq)
)
"""Each chunk row's part of [start, stop) alone: a 32-byte slice copies 32 bytes."""


class SqliteFileReads(FileReads):
    """Entries, small ranges and slices read on the event loop from a SQLite file."""

    def __init__(self, database: Database, blobs: DatabaseBlobs, path: str) -> None:
        super().__init__(database, blobs)
        self.chunk_bytes = blobs.chunk_bytes
        self.connection = LoopConnection(path)

    async def find(self, node_id: str, index: int) -> files.Stored:
        if index in files.GENERATED:
            return await super().find(node_id, index)  # rendered from the document
        found = self.connection.get().execute(_ENTRY, {"index": index, "node_id": node_id})
        found = found.fetchone()
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        name, media_type, digest, size, created, mesh = found
        if name is None:
            raise NotFound(f"node {node_id!r} has no file {index}", loc=("index",))
        facts = orjson.loads(mesh) if mesh is not None else None
        stamp = stored_datetime(created)
        return files.Stored(
            files.info(node_id, index, name, media_type, digest, size, stamp, facts)
        )

    async def read(self, stored: files.Stored, start: int, stop: int) -> bytes:
        if stored.content is not None:
            return stored.content[start:stop]
        return self._bytes(stored.info.sha256, start, stop)

    async def slice(
        self, node_id: str, index: int, sid: str, n: int, now: datetime, *, caller: Principal
    ) -> tuple[bytes, dict[str, str]]:
        found = (
            self.connection.get()
            .execute(_SESSION, {"sid": sid, "index": index, "node_id": node_id})
            .fetchone()
        )
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        values = dict(zip(_SLICE_COLUMNS, found, strict=True))
        if values["id"] is None:
            raise transfers.no_session(sid)
        transfers.require_opener(caller, values["token_id"], transfers.no_session(sid))
        values["expires_at"] = stored_datetime(values["expires_at"])
        state = transfers.state_of(values)
        check_alive(state, now)
        span = slice_span(state, n)
        data = self._bytes(values["sha256"], span.start, span.stop)
        return data, span.headers(len(data), state.slice_size)

    def _bytes(self, digest: str, start: int, stop: int) -> bytes:
        if stop <= start:
            return b""
        size = self.chunk_bytes
        first, last = start // size, (stop - 1) // size
        found = (
            self.connection.get()
            .execute(
                _CHUNKS,
                {
                    "start": start,
                    "stop": stop,
                    "size": size,
                    "sha256": digest,
                    "first": first,
                    "last": last,
                },
            )
            .fetchall()
        )
        if [seq for seq, _ in found] != list(range(first, last + 1)):
            raise LookupError(f"blob {digest} lacks chunks in {first}..{last}")
        return b"".join(part for _, part in found)

    def close(self) -> None:
        self.connection.close()
