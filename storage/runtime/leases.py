"""Leases: which process leads a simulation run, held for as long as that process lives.

On PostgreSQL a lease is a session advisory lock on a connection kept for
leases alone: when the process dies, its connection closes and the lease is
free for another process to take.  A lease held is checked by using the
connection (:meth:`Leases.healthy`): a process whose connection broke has
lost every lease it held, and must stop driving.

On SQLite (one machine) a lease is an exclusive ``flock`` on a file beside
the database, released by the kernel when the process dies: several
processes over one file elect leaders the same way.  An in-memory database
has one process, which leads everything.
"""

from __future__ import annotations

import fcntl
import os
import threading
from pathlib import Path

import psycopg
from sqlalchemy.engine import make_url

from lom.errors import Unavailable

LEASE_CLASS = "lom-run:"
"""A run's advisory-lock key is (hash of this and the schema, the run's number): servers
sharing a database in two schemas do not meet."""
BRIDGE = 0
"""The lease of the process that runs the MQTT bridge.  Runs are numbered from 1; the
server's own roles take the numbers below, each its own."""
HOUSEKEEPING = -1
"""The lease of the process that keeps house (storage.runtime.housekeeping)."""


class Leases:
    def __init__(self, database_url: str) -> None:
        url = make_url(database_url)
        self._lock = threading.Lock()
        self._held: dict[int, int | None] = {}
        self._connection: psycopg.Connection[tuple[object, ...]] | None = None
        self._conninfo: str | None = None
        self._dir: Path | None = None
        self._closed = False
        if url.get_backend_name() == "postgresql":
            self._conninfo = url.set(drivername="postgresql").render_as_string(hide_password=False)
        elif url.database and url.database != ":memory:":
            self._dir = Path(f"{url.database}.leases")

    def acquire(self, n: int) -> bool:
        """Take the lease of run ``n`` if no process holds it; whether this one now does."""
        with self._lock:
            if n in self._held:
                return True
            if self._closed:
                raise Unavailable("this process is closing: it takes no lease")
            if self._conninfo is not None:
                try:
                    row = (
                        self._pg()
                        .execute(
                            "SELECT pg_try_advisory_lock(hashtext(%s || current_schema()), %s)",
                            (LEASE_CLASS, n),
                        )
                        .fetchone()
                    )
                except psycopg.Error as exc:
                    self._drop()
                    raise Unavailable("the database is away: no lease can be taken now") from exc
                if not row or not row[0]:
                    return False
                self._held[n] = None
                return True
            if self._dir is None:
                self._held[n] = None
                return True
            self._dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self._dir / f"sim-{n}.lock", os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return False
            self._held[n] = fd
            return True

    def release(self, n: int) -> None:
        with self._lock:
            if n not in self._held:
                return
            fd = self._held.pop(n)
            if fd is not None:
                os.close(fd)  # closing drops the flock
            elif self._connection is not None and not self._connection.closed:
                try:
                    self._connection.execute(
                        "SELECT pg_advisory_unlock(hashtext(%s || current_schema()), %s)",
                        (LEASE_CLASS, n),
                    )
                except psycopg.Error:
                    self._drop()

    def healthy(self) -> bool:
        """Whether the leases held are still held (False: all are lost, and forgotten)."""
        with self._lock:
            if self._conninfo is None or not self._held:
                return True
            try:
                self._pg().execute("SELECT 1")
                return True
            except psycopg.Error:
                self._drop()
                return False

    def held(self) -> set[int]:
        with self._lock:
            return set(self._held)

    def close(self) -> None:
        """Let every lease go; from now on none is taken (a claim still running on a worker
        thread when its process closes would open a connection nobody closes)."""
        with self._lock:
            self._closed = True
            for fd in self._held.values():
                if fd is not None:
                    os.close(fd)
            self._held.clear()
            if self._connection is not None:
                self._connection.close()
                self._connection = None

    def _pg(self) -> psycopg.Connection[tuple[object, ...]]:
        if self._connection is None or self._connection.closed:
            assert self._conninfo is not None
            self._held.clear()  # a new connection holds nothing the old one did
            self._connection = psycopg.connect(self._conninfo, autocommit=True)
        return self._connection

    def _drop(self) -> None:
        self._held.clear()
        if self._connection is not None:
            self._connection.close()
            self._connection = None
