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
from contextlib import contextmanager
from datetime import datetime

import orjson
from anyio import to_thread

from lom.access import Principal
from lom.errors import NotFound
from lom.file_transfer import FileRequest, FileStatus, SessionState, check_alive, slice_span
from storage import files, transfers
from storage.blobs import BlobStore, DatabaseBlobs
from storage.db import Database
from storage.sqlite_loop import LoopConnection, stored_datetime

Read = Callable[[files.Stored, int, int], Iterator[bytes]]
"""Bytes ``start`` to ``stop`` of a stored file, a chunk at a time."""


class FileReads:
    """Reads node files and transfer slices through the database's read transactions."""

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


_ENTRY = """
SELECT f.name, f.media_type, f.sha256, f.size, f.created_at, f.mesh
FROM nodes AS n LEFT JOIN node_files AS f ON f.node_pk = n.pk AND f.idx = ?
WHERE n.id = ?
"""
_SESSION = transfers.sqlite_probe(
    (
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
)
# each chunk row gives only its part of [start, stop): a 32-byte slice copies 32 bytes
_CHUNKS = """
SELECT seq, substr(data, max(:start - seq * :size, 0) + 1,
                   min(:stop - seq * :size, :size) - max(:start - seq * :size, 0))
FROM blob_chunks
WHERE sha256 = :sha256 AND seq BETWEEN :first AND :last
ORDER BY seq
"""


class SqliteFileReads(FileReads):
    """Entries, small ranges and slices read on the event loop from a SQLite file."""

    def __init__(self, database: Database, blobs: DatabaseBlobs, path: str) -> None:
        super().__init__(database, blobs)
        self.chunk_bytes = blobs.chunk_bytes
        self.connection = LoopConnection(path)

    async def find(self, node_id: str, index: int) -> files.Stored:
        if index in files.GENERATED:
            return await super().find(node_id, index)  # rendered from the document
        found = self.connection.get().execute(_ENTRY, (index, node_id)).fetchone()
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
        found = self.connection.get().execute(_SESSION, (sid, index, node_id)).fetchone()
        if found is None:
            raise NotFound(f"no node {node_id!r}", loc=("id",))
        if found[0] is None:
            raise transfers.no_session(sid)
        transfers.require_opener(caller, found[1], transfers.no_session(sid))
        request, status, slice_size, window, acked, next_slice, ptr, length, timeout = found[2:11]
        expires, digest = found[11:]
        state = SessionState(
            id=sid,
            request=FileRequest(request),
            status=FileStatus(status),
            slice_size=slice_size,
            window=window,
            acked_window=acked,
            next_slice=next_slice,
            rw_ptr=ptr,
            rw_length=length,
            receive_timeout_ms=timeout,
            expires_at=stored_datetime(expires),
        )
        check_alive(state, now)
        span = slice_span(state, n)
        data = self._bytes(digest, span.start, span.stop)
        return data, span.headers(len(data), slice_size)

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
