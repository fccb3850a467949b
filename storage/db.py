"""Engines and sessions.

SQLite gets WAL, foreign keys and a busy timeout on every connection, and
transactions that write start with ``BEGIN IMMEDIATE``: a deferred
transaction that reads first and writes later fails with SQLITE_BUSY when a
writer got in between, which the busy timeout cannot cure.

SQLite's busy handler is not fair: a waiting writer sleeps and retries, and
a newcomer may take the lock first, again and again, until the waiter's
timeout runs out (a 503 under load).  So a process's writers of one SQLite
file take turns at a :class:`WriteGate` first, in the order they came, and
meet SQLite's busy handler only for writers of other processes.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import orjson
from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from storage.config import Settings

WRITE = "lom_write"
"""Execution option marking a connection whose transaction will write."""


def _json_dumps(value: Any) -> str:
    return orjson.dumps(value).decode()


def _json_loads(value: Any) -> Any:
    # SQLite gives a JSON column NUMERIC affinity, so a bare number comes back as one
    return orjson.loads(value) if isinstance(value, str | bytes) else value


def sqlite_file(database_url: str) -> Path | None:
    """The file a SQLite URL names (None: another database, or SQLite in memory)."""
    url = make_url(database_url)
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
        return Path(str(url.database))
    return None


def make_engine(settings: Settings, **kwargs: Any) -> Engine:
    """Create the engine for ``settings.database_url``.

    JSON columns go through orjson: bulk imports spend much of their time
    serialising column values, and orjson does it several times faster.
    """
    url = make_url(settings.database_url)
    kwargs.setdefault("json_serializer", _json_dumps)
    kwargs.setdefault("json_deserializer", _json_loads)
    if url.get_backend_name() != "sqlite":
        kwargs.setdefault("pool_size", settings.db_pool_size)
        kwargs.setdefault("pool_pre_ping", True)
        return create_engine(url, **kwargs)
    if (path := sqlite_file(settings.database_url)) is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url, **kwargs)
    backstop = WAL_BACKSTOP_PAGES if settings.sqlite_checkpoint_s > 0 else 1000
    _configure_sqlite(engine, settings.sqlite_busy_timeout_ms, backstop)
    return engine


WAL_BACKSTOP_PAGES = 25_000
"""SQLite: the write-ahead log's size (pages of 4 KiB, about 100 MB) at which a commit
copies it into the database itself, when a background checkpoint
(storage.runtime.checkpointer) is meant to: a process without one, or one that falls
behind, still keeps the log bounded."""


WAL_KEPT_BYTES = 64 * 1024 * 1024
"""SQLite: the write-ahead log's file is cut back to this once the log starts again (it
keeps the size it reached otherwise)."""


def _configure_sqlite(engine: Engine, busy_timeout_ms: int, autocheckpoint_pages: int) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # hand transaction control to SQLAlchemy's "begin" event below
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cursor.execute(f"PRAGMA wal_autocheckpoint={int(autocheckpoint_pages)}")
        cursor.execute(f"PRAGMA journal_size_limit={WAL_KEPT_BYTES}")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        immediate = connection.get_execution_options().get(WRITE, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


class WriteQueueTimeout(OperationalError):
    """A writer waited longer than ``LOM_SQLITE_WRITE_QUEUE_MS`` for its turn.

    An OperationalError, as SQLite's own "database is locked" is: every caller
    that copes with a busy database copes with this the same way (a 503, a
    frame kept for the next write).
    """


class WriteGate:
    """Writers of one SQLite file in one process, one at a time, first come first served.

    A thread that holds the gate may enter again (a nested write).  The event
    loop's writers only ever :meth:`try_enter`, never wait.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._queue: deque[threading.Event] = deque()
        self._owner: int | None = None
        self._depth = 0
        self.turns = 0
        """Writers that waited for their turn (the gate was taken when they came)."""
        self.timeouts = 0
        """Writers that gave up waiting."""
        self.longest_wait_s = 0.0
        self.writes = 0
        """Turns taken, at once or after waiting (a nested entry is not one)."""
        self.held_s = 0.0
        """How long the turns taken have held the gate, in all: against the time they
        took, how busy this process's one writer is."""
        self.longest_held_s = 0.0
        self._since = 0.0

    @property
    def waiting(self) -> int:
        return len(self._queue)

    def try_enter(self) -> bool:
        """Enter at once if nobody holds the gate nor waits for it."""
        me = threading.get_ident()
        with self._lock:
            if self._owner == me:
                self._depth += 1
                return True
            if self._owner is None and not self._queue:
                self._owner, self._depth = me, 1
                self._taken()
                return True
            return False

    def _taken(self) -> None:
        """A turn begins (under ``_lock``)."""
        self.writes += 1
        self._since = time.monotonic()

    def enter(self, timeout_s: float) -> None:
        """Wait for this thread's turn; :class:`WriteQueueTimeout` after ``timeout_s``."""
        if self.try_enter():
            return
        me = threading.get_ident()
        turn = threading.Event()
        with self._lock:
            self._queue.append(turn)
            self.turns += 1
        started = time.monotonic()
        if not turn.wait(timeout_s):
            with self._lock:
                if not turn.is_set():  # still queued: leave the queue
                    self._queue.remove(turn)
                    self.timeouts += 1
                    raise WriteQueueTimeout(
                        "waiting for this process's other SQLite writers",
                        None,
                        TimeoutError(
                            f"no turn to write within {timeout_s * 1000:.0f} ms "
                            "(LOM_SQLITE_WRITE_QUEUE_MS)"
                        ),
                    )
        with self._lock:  # handed over by leave(): this thread owns the gate now
            self._owner, self._depth = me, 1
            self.longest_wait_s = max(self.longest_wait_s, time.monotonic() - started)
            self._taken()

    def leave(self) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth > 0:
                return
            held = time.monotonic() - self._since
            self.held_s += held
            self.longest_held_s = max(self.longest_held_s, held)
            self._owner = None
            if self._queue:
                # the next in line owns it from now: nobody can slip in between
                self._owner = -1
                self._queue.popleft().set()

    def counts(self) -> dict[str, float]:
        """What the gate has seen since the process started, as ``GET /health`` shows it."""
        with self._lock:
            return {
                "writes": self.writes,
                "held_s": round(self.held_s, 3),
                "longest_held_ms": round(self.longest_held_s * 1000, 1),
                "waited": self.turns,
                "longest_wait_ms": round(self.longest_wait_s * 1000, 1),
                "timeouts": self.timeouts,
            }

    @contextmanager
    def held(self, timeout_s: float) -> Iterator[None]:
        self.enter(timeout_s)
        try:
            yield
        finally:
            self.leave()


_GATES: dict[str, WriteGate] = {}
_GATES_LOCK = threading.Lock()


def gate_for(engine: Engine) -> WriteGate | None:
    """The one gate of this process for ``engine``'s SQLite file (None: not SQLite)."""
    url = engine.url
    if url.get_backend_name() != "sqlite":
        return None
    if not url.database or url.database == ":memory:":
        return WriteGate()  # a database of its own: nobody else in the process shares it
    key = str(Path(url.database).resolve())
    with _GATES_LOCK:
        return _GATES.setdefault(key, WriteGate())


class Database:
    """The engine plus the two kinds of transaction a caller may ask for."""

    shares_one_connection = False
    """Whether every session is on one connection (a test's transaction): then nothing
    may read it from another thread or connection (see api.services.Wiring)."""

    def __init__(self, engine: Engine, *, write_queue_ms: int = 30_000) -> None:
        self.engine = engine
        self._writer = engine.execution_options(**{WRITE: True})
        self.gate = gate_for(engine)
        """SQLite: the turns this process's writers take (None on PostgreSQL)."""
        self.write_queue_s = write_queue_ms / 1000
        self.on_events: list[Callable[[], None]] = []
        """Called (on the committing thread) after a commit that appended events."""

    @property
    def postgres(self) -> bool:
        return self.engine.dialect.name == "postgresql"

    def wake(self) -> None:
        for callback in list(self.on_events):
            callback()

    @classmethod
    def open(cls, settings: Settings) -> Database:
        return cls(make_engine(settings), write_queue_ms=settings.sqlite_write_queue_ms)

    @contextmanager
    def read(self) -> Iterator[Session]:
        """A session in a transaction that only reads: it is rolled back, never committed."""
        with Session(self.engine, expire_on_commit=False) as session:
            session.begin()
            try:
                yield session
            finally:
                session.rollback()

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A session in a transaction committed on success, rolled back on any error.

        On SQLite the transaction waits its turn at :attr:`gate` first.
        """
        if self.gate is None:
            with self._writing() as session:
                yield session
            return
        with self.gate.held(self.write_queue_s), self._writing() as session:
            yield session

    @contextmanager
    def _writing(self) -> Iterator[Session]:
        with (
            Session(self._writer, expire_on_commit=False, info={"lom_wake": self.wake}) as session,
            session.begin(),
        ):
            yield session

    @contextmanager
    def snapshot(self) -> Iterator[Session]:
        """A read transaction that sees one consistent state for as long as it lasts.

        SQLite's WAL gives a deferred transaction that from its first read;
        PostgreSQL needs REPEATABLE READ (READ COMMITTED would let an export
        mix states and produce a document that does not import back).
        """
        bind = self.engine
        if self.engine.dialect.name == "postgresql":
            bind = self.engine.execution_options(isolation_level="REPEATABLE READ")
        with Session(bind, expire_on_commit=False) as session, session.begin():
            yield session

    def dispose(self) -> None:
        self.engine.dispose()
