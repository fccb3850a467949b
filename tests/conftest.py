"""Fixtures: one suite, run against SQLite and PostgreSQL.

Each backend gets a freshly migrated database for the session (a temporary
SQLite file; a throw-away schema in PostgreSQL's ``test`` database).  Each
test runs inside an outer transaction that is rolled back at the end; the
app's own ``with session.begin()`` becomes a savepoint (SQLAlchemy's
"joining a session into an external transaction" recipe).

PostgreSQL tests skip when the server is unreachable, unless
``LOM_REQUIRE_POSTGRES=1`` (as in CI), which makes that an error.
"""

from __future__ import annotations

import os
import re
import secrets
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import InterfaceError, OperationalError
from sqlalchemy.orm import Session

from api import services
from api.deps import services_of
from api.main import create_app
from lom.access import Scope, TokenCreate
from storage import orm, tokens
from storage.config import Settings, get_settings
from storage.db import Database, make_engine
from storage.files.blobs import DatabaseBlobs
from storage.migrate import upgrade
from storage.types import utcnow
from tests.connection_origins import remember_origins

PG_ADMIN_URL = os.environ.get(
    "LOM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REQUIRE_PG = os.environ.get("LOM_REQUIRE_POSTGRES") == "1"
BACKENDS = ["sqlite", "postgresql"]
remember_origins()  # a leaked connection is reported with the stack that opened it


def _postgres_reachable() -> str | None:
    engine = create_engine(PG_ADMIN_URL)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except (OperationalError, InterfaceError) as exc:
        return f"{type(exc).__name__}: {exc}"
    finally:
        engine.dispose()
    return None


@contextmanager
def fresh_database_url(backend: str, tmp: Path, *, migrated: bool = True) -> Iterator[str]:
    """A migrated, empty database for ``backend``; removed afterwards.

    Not ``migrated``: a PostgreSQL schema holding no table, or a SQLite file
    not yet made.
    """
    if backend == "sqlite":
        url = f"sqlite:///{tmp / 'lom.db'}"
        if migrated:
            engine = make_engine(Settings(database_url=url))
            upgrade(engine)
            engine.dispose()
        yield url
        return
    problem = _postgres_reachable()
    if problem is not None:
        if REQUIRE_PG:
            pytest.fail(f"PostgreSQL is required (LOM_REQUIRE_POSTGRES=1) but: {problem}")
        pytest.skip(f"PostgreSQL not reachable: {problem}")
    schema = f"lom_test_{secrets.token_hex(4)}"
    # pinged at checkout: the schema is dropped at the end on a connection that may have
    # outlived a restart of the cluster (tests/e2e/test_database_away.py restarts it)
    admin = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT", pool_pre_ping=True)
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = make_url(PG_ADMIN_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    rendered = url.render_as_string(hide_password=False)
    if migrated:
        engine = make_engine(Settings(database_url=rendered))
        upgrade(engine)
        engine.dispose()
    try:
        yield rendered
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


@pytest.fixture(scope="session", params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="session")
def database_url(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with fresh_database_url(backend, tmp_path_factory.mktemp(backend)) as url:
        yield url


@pytest.fixture(scope="session")
def engine(database_url: str) -> Iterator[Engine]:
    engine = make_engine(Settings(database_url=database_url))
    yield engine
    engine.dispose()


class RollbackDatabase(Database):
    """Every session joins one outer transaction, rolled back when the test ends."""

    shares_one_connection = True

    def __init__(self, engine: Engine, connection: Connection) -> None:
        super().__init__(engine)
        self.connection = connection
        self._kinds: list[str] = []
        """The kinds of the sessions open now, innermost last."""
        event.listen(connection, "before_cursor_execute", self._refuse_writes_in_reads)

    @contextmanager
    def _session(self, kind: str) -> Iterator[Session]:
        self._kinds.append(kind)
        try:
            with Session(
                bind=self.connection,
                join_transaction_mode="create_savepoint",
                expire_on_commit=False,
            ) as session:
                session.begin()
                try:
                    yield session
                    if kind == "write":
                        session.commit()
                finally:
                    session.rollback()  # a read leaves nothing behind, as in production
        finally:
            self._kinds.pop()

    @contextmanager
    def read(self) -> Iterator[Session]:
        with self._session("read") as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        with self._session("write") as session:
            yield session

    @contextmanager
    def snapshot(self) -> Iterator[Session]:
        with self._session("read") as session:
            yield session

    def _refuse_writes_in_reads(self, *args: Any) -> None:
        statement: str = args[2]
        if self._kinds and self._kinds[-1] == "read" and _WRITES.match(statement):
            raise AssertionError(
                "a write inside database.read(), which production rolls back: "
                + " ".join(statement.split())[:120]
            )


_WRITES = re.compile(r"\s*(INSERT|UPDATE|DELETE|CREATE|DROP|ALTER)\b", re.IGNORECASE)


@pytest.fixture
def database(engine: Engine) -> Iterator[RollbackDatabase]:
    connection = engine.connect()
    outer = connection.begin()
    try:
        yield RollbackDatabase(engine, connection)
    finally:
        outer.rollback()
        connection.close()


@pytest.fixture
def session(database: RollbackDatabase) -> Iterator[Session]:
    with database.write() as session:
        yield session


def settings_for_tests(database_url: str, **overrides: Any) -> Settings:
    """The settings tests run with: no rate limit (the suite is one fast caller)."""
    return Settings(
        database_url=database_url,
        **{"rate_per_s": 0, "anonymous_rate_per_s": 0, "token_cache_s": 0, **overrides},
    )


@pytest.fixture
def admin_token(database: RollbackDatabase) -> str:
    """A token with every scope, in the test's database."""
    return make_token(database, "test admin", [Scope.admin])


def make_token(database: Database, name: str, scopes: list[Scope], **limits: list[str]) -> str:
    with database.write() as s:
        return tokens.create(s, TokenCreate(name=name, scopes=scopes, **limits), utcnow()).token


def build_app(database: RollbackDatabase, database_url: str, **overrides: Any) -> Any:
    """The app over the test's transaction, with ``overrides`` to its settings.

    Its services are built as the server's are (:func:`api.services.build`);
    over the test's one connection that means inline: the data is
    uncommitted, so nothing may read it through another connection, and
    runs, agents and route searches do their work inside the request.
    """
    settings = settings_for_tests(database_url, **overrides)
    # tiny chunks: ranges cross rows
    built = services.build(settings, database, blobs=DatabaseBlobs(chunk_bytes=64))
    assert built.wiring is services.Wiring.INLINE
    return create_app(settings, services=built)


@pytest.fixture
def app(database: RollbackDatabase, database_url: str) -> Iterator[Any]:
    application = build_app(database, database_url)
    yield application
    close_app(application)


@pytest.fixture
def app_with(database: RollbackDatabase, database_url: str) -> Iterator[Any]:
    """Build the app with some settings changed: ``app_with(reads_need_token=True)``."""
    built: list[Any] = []

    def make(**overrides: Any) -> Any:
        built.append(build_app(database, database_url, **overrides))
        return built[-1]

    yield make
    for application in built:
        close_app(application)


def close_app(application: Any) -> None:
    """What the lifespan would close: what the services hold open."""
    services_of(application).close()


@pytest.fixture
def cli_db(backend: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """A fresh database the ``lom`` command finds through LOM_DATABASE_URL."""
    with fresh_database_url(backend, tmp_path) as url:
        monkeypatch.setenv("LOM_DATABASE_URL", url)
        get_settings.cache_clear()
        yield url
    get_settings.cache_clear()


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture
async def client(app: Any, admin_token: str) -> AsyncIterator[httpx.AsyncClient]:
    """The API as an admin sees it (tests/api/test_auth.py covers everyone else)."""
    async with api_client(app, admin_token) as c:
        yield c


def api_client(app: Any, token: str | None) -> httpx.AsyncClient:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    transport = httpx.ASGITransport(app=app)
    return httpx.AsyncClient(
        transport=transport, base_url="http://lom.test/api/v1", headers=headers
    )


async def socket_answer(app: Any, path: str, token: str | None = None) -> list[dict[str, Any]]:
    """What a WebSocket on ``app`` sends a client (with ``token`` as its Bearer header) that
    connects and then goes away at once; ``path`` may carry a query."""
    sent: list[dict[str, Any]] = []
    inbox = [{"type": "websocket.connect"}]

    async def receive() -> dict[str, Any]:
        return inbox.pop(0) if inbox else {"type": "websocket.disconnect", "code": 1000}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    headers = [(b"authorization", f"Bearer {token}".encode())] if token else []
    path, _, query = path.partition("?")
    scope = {
        "type": "websocket",
        "path": path,
        "raw_path": path.encode(),
        "query_string": query.encode(),
        "headers": headers,
        "scheme": "ws",
        "server": ("lom.test", 80),
        "client": ("127.0.0.1", 1),
        "subprotocols": [],
        "root_path": "",
        "app": app,
    }
    await app(scope, receive, send)
    return sent


async def socket_close_code(app: Any, path: str, query: str = "") -> int:
    """Open a WebSocket on ``app`` by raw ASGI; the code it is closed with, before accepting."""
    sent = await socket_answer(app, f"{path}?{query}" if query else path)
    (closed,) = [m for m in sent if m["type"] == "websocket.close"]
    assert not [m for m in sent if m["type"] == "websocket.accept"]
    return int(closed["code"])


@pytest.fixture
def snapshot(database: RollbackDatabase) -> Any:
    """A callable returning every row of every table, to prove a failed request changed nothing."""

    def take() -> dict[str, list[tuple[Any, ...]]]:
        out = {}
        with database.read() as s:
            for table in orm.Base.metadata.sorted_tables:
                if table.name == "rate_buckets":  # what callers spent, not what is stored
                    continue
                rows = s.execute(table.select()).all()
                out[table.name] = sorted((tuple(r) for r in rows), key=repr)
        return out

    return take
