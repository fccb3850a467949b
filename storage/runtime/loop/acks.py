"""Window acknowledgements, the one write a send session makes.

A receiver acknowledges every window, so with windows of 16 slices the
acknowledgement cost as much as all the slices of its window together:
most of it a worker-thread hop and the ORM session around three small
statements.  On a SQLite file, :class:`SqliteAcks` makes the write on the
event loop when this process's write gate (storage.db) and SQLite's write
lock are both free at once (it never waits for either), and otherwise
waits its turn in a worker thread like any other write.  bench/transfer.py
measures it.  Either way only the session's opener may acknowledge; anyone
else is told there is no such session.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol

from anyio import to_thread
from sqlalchemy import bindparam, update
from sqlalchemy.exc import OperationalError

from lom.access import Principal
from lom.errors import NotFound
from lom.file_transfer import FileStatusBody, acknowledgement
from storage import orm
from storage.db import Database
from storage.files import transfers
from storage.nodes import rows
from storage.runtime.loop.sqlite_loop import (
    LoopConnection,
    loop_sql,
    storable_datetime,
    stored_datetime,
)


@dataclass(frozen=True, slots=True)
class WindowAck:
    """Window ``window`` of send session ``sid`` on file ``index`` of node ``node_id``
    acknowledged at ``now``, ``next_packet`` the first of its slices not received."""

    node_id: str
    index: int
    sid: str
    window: int
    next_packet: int
    now: datetime


class AckWriter(Protocol):
    """Where a window acknowledgement is written: each answers as
    :func:`storage.files.transfers.acknowledge` does in a session, errors and all."""

    async def acknowledge(self, ack: WindowAck, *, caller: Principal) -> FileStatusBody: ...

    def close(self) -> None: ...


class Acks:
    """:class:`AckWriter` through the database's writing transactions, in a worker thread."""

    def __init__(self, database: Database) -> None:
        self.database = database

    async def acknowledge(self, ack: WindowAck, *, caller: Principal) -> FileStatusBody:
        """``caller``'s acknowledgement of a window of the session it opened."""
        return await to_thread.run_sync(self._write, ack, caller)

    def _write(self, ack: WindowAck, caller: Principal) -> FileStatusBody:
        with self.database.write() as session:
            return transfers.acknowledge(
                session,
                ack.node_id,
                ack.index,
                ack.sid,
                ack.window,
                ack.next_packet,
                ack.now,
                caller=caller,
            )

    def close(self) -> None:
        return None


_COLUMNS = (
    "id",
    "token_id",
    "node_pk",
    "file_index",
    "request",
    "status",
    "slice_size",
    "window",
    "receive_timeout_ms",
    "sha256",
    "size",
    "rw_ptr",
    "rw_length",
    "acked_window",
    "next_slice",
    "name",
    "expires_at",
)
_SESSION = loop_sql(transfers.session_probe(_COLUMNS))
_FILES = loop_sql(transfers.FILE_COUNT)
_WRITABLE = frozenset({"acked_window", "expires_at"})
_SESSIONS = rows.table_of(orm.TransferSession)
_UPDATES = {
    columns: loop_sql(
        update(_SESSIONS)
        .where(_SESSIONS.c.id == bindparam("sid"))
        .values({c: bindparam(c) for c in sorted(columns)})
    )
    for columns in (
        frozenset({"acked_window"}),
        frozenset({"expires_at"}),
        _WRITABLE,
    )
}
"""What an acknowledgement may change, each set of columns compiled once."""
_BUSY = frozenset({"SQLITE_BUSY", "SQLITE_LOCKED"})


class SqliteAcks(Acks):
    """Acknowledgements written on the event loop when nothing else is writing."""

    def __init__(self, database: Database, path: str) -> None:
        super().__init__(database)
        self.connection = LoopConnection(path, writable=True)

    async def acknowledge(self, ack: WindowAck, *, caller: Principal) -> FileStatusBody:
        gate = self.database.gate
        # this process's writers queued, or another process writing: wait off the loop
        if gate is None or gate.try_enter():
            try:
                done = self._write_now(ack, caller)
            finally:
                if gate is not None:
                    gate.leave()
            if done is not None:
                return done
        return await super().acknowledge(ack, caller=caller)

    def _write_now(self, ack: WindowAck, caller: Principal) -> FileStatusBody | None:
        """The acknowledgement written here, or None if SQLite's write lock is taken."""
        connection = self.connection.get()
        try:
            connection.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if exc.sqlite_errorname not in _BUSY:
                raise OperationalError("BEGIN IMMEDIATE", None, exc) from exc
            return None
        with self._committed(connection):
            return self._write_here(connection, ack, caller)

    @contextmanager
    def _committed(self, connection: sqlite3.Connection) -> Iterator[None]:
        """Commit what the block wrote, or roll it back; a connection that failed is dropped."""
        try:
            yield
        except BaseException:
            self._end(connection, "ROLLBACK")
            raise
        self._end(connection, "COMMIT")

    def _end(self, connection: sqlite3.Connection, statement: str) -> None:
        try:
            connection.execute(statement)
        except sqlite3.Error as exc:
            # a transaction left open would hold SQLite's write lock for good
            self.connection.close()
            raise OperationalError(statement, None, exc) from exc

    def _write_here(
        self, connection: sqlite3.Connection, ack: WindowAck, caller: Principal
    ) -> FileStatusBody:
        sid = ack.sid
        found = connection.execute(
            _SESSION, {"sid": sid, "index": ack.index, "node_id": ack.node_id}
        ).fetchone()
        if found is None:
            raise NotFound(f"no node {ack.node_id!r}", loc=("id",))
        values: dict[str, Any] = dict(zip(_COLUMNS, found, strict=True))
        if values["id"] is None:
            raise transfers.no_session(sid)
        transfers.require_opener(caller, values["token_id"], transfers.no_session(sid))
        values["expires_at"] = stored_datetime(values["expires_at"])
        changes = acknowledgement(transfers.state_of(values), ack.window, ack.next_packet, ack.now)
        if changes:
            assert changes.keys() <= _WRITABLE
            stored = {
                k: storable_datetime(v) if isinstance(v, datetime) else v
                for k, v in changes.items()
            }
            connection.execute(_UPDATES[frozenset(stored)], {**stored, "sid": sid})
            values.update(changes)
        (count,) = connection.execute(_FILES, {"node_pk": values["node_pk"]}).fetchone()
        return transfers.status_body(values, count)

    def close(self) -> None:
        self.connection.close()
