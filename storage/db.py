"""Engines and sessions.

SQLite gets WAL, foreign keys and a busy timeout on every connection, and
transactions that write start with ``BEGIN IMMEDIATE``: a deferred
transaction that reads first and writes later fails with SQLITE_BUSY when a
writer got in between, which the busy timeout cannot cure.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import orjson
from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from storage.config import Settings

WRITE = "lom_write"
"""Execution option marking a connection whose transaction will write."""


def _json_dumps(value: Any) -> str:
    return orjson.dumps(value).decode()


def _json_loads(value: Any) -> Any:
    # SQLite gives a JSON column NUMERIC affinity, so a bare number comes back as one
    return orjson.loads(value) if isinstance(value, str | bytes) else value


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
    if url.database and url.database != ":memory:":
        Path(url.database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url, **kwargs)
    _configure_sqlite(engine, settings.sqlite_busy_timeout_ms)
    return engine


def _configure_sqlite(engine: Engine, busy_timeout_ms: int) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # hand transaction control to SQLAlchemy's "begin" event below
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        immediate = connection.get_execution_options().get(WRITE, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


class Database:
    """The engine plus the two kinds of transaction a caller may ask for."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._writer = engine.execution_options(**{WRITE: True})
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
        return cls(make_engine(settings))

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
        """A session in a transaction committed on success, rolled back on any error."""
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
