"""SQLite connections used on the event loop, for work too small to hand to a thread.

Under WAL each statement in autocommit mode is its own snapshot of the
latest commit (of any process), and an indexed probe takes microseconds,
while a hop to a worker thread costs 0.3 ms or more here.  Readers open the
file read-only; a writer never waits on the loop (its busy timeout is 0,
and it only tries this process's write gate, storage.db), so a caller that
finds the database locked, or other writers queued, goes to a worker thread
instead, where it takes its place in the queue.
Only the event loop's thread uses these connections.
"""

from __future__ import annotations

import sqlite3
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy.sql import ClauseElement

from storage.compiled import driver_sql, time_param
from storage.db import Database


def loop_sql(statement: ClauseElement) -> str:
    """``statement``, built from the ORM's tables, as the loop's own sqlite3 connections run
    it: compiled once, where it is defined, its parameters named (``:name``, from a dict;
    storage.compiled)."""
    return driver_sql(statement, "sqlite")


def sqlite_path(database: Database) -> str | None:
    """The file behind ``database``, or None when it is not a SQLite file."""
    url = database.engine.url
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
        return str(url.database)
    return None


MMAP_BYTES = 1 << 30
"""How much of the file readers map.  A read then costs no system call per page,
and a commit by another connection, which empties SQLite's own page cache,
costs no re-reads: bench/lom_read.py on a 700 MB database went from 0.37-0.42
of bare Starlette's rate to 0.53-0.55 with it."""


class LoopConnection:
    """Opened on first use, closed with the app; autocommit unless a caller says BEGIN."""

    def __init__(self, path: str, *, writable: bool = False) -> None:
        self.path = path
        self.writable = writable
        self._connection: sqlite3.Connection | None = None

    def get(self) -> sqlite3.Connection:
        if self._connection is None:
            uri = Path(self.path).resolve().as_uri() + ("" if self.writable else "?mode=ro")
            connection = sqlite3.connect(
                uri, uri=True, isolation_level=None, check_same_thread=False, timeout=0
            )
            if self.writable:
                # as storage.db sets for its own connections; these are per connection
                connection.execute("PRAGMA foreign_keys=ON")
                connection.execute("PRAGMA synchronous=NORMAL")
                # the automatic checkpoint stays on: without it a long transfer, whose
                # acks may be the only commits, would grow the WAL without end; one
                # every 1000 acks copies the few distinct pages they touched
            else:
                connection.execute(f"PRAGMA mmap_size={MMAP_BYTES}")
            self._connection = connection
        return self._connection

    def close(self) -> None:
        if self._connection is not None:
            self._connection.close()
            self._connection = None


def stored_datetime(value: str) -> datetime:
    """A UTC column as SQLAlchemy writes it to SQLite (naive ISO text)."""
    return datetime.fromisoformat(value).replace(tzinfo=UTC)


def storable_datetime(value: datetime) -> str:
    """The text SQLAlchemy would write for ``value`` in a UTC column."""
    return str(time_param("sqlite", value))
