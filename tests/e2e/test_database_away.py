"""A running server whose PostgreSQL goes away and comes back, and one that starts without it.

The first test stops the shared cluster for a few seconds (and always starts
it again); the second points a server at a loopback relay to PostgreSQL that
is closed until the test opens it, so the cluster stays up.
"""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.pool import NullPool

from storage.config import Settings
from storage.db import make_engine
from storage.migrate import upgrade
from tests.conftest import PG_ADMIN_URL, fresh_database_url
from tests.e2e.conftest import _free_port, admin_token, serving
from tests.factories import node, unique

COMEBACK_S = 60.0
"""The most a server may take to serve again once its database answers."""


def poll(until: Callable[[], bool], seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        with suppress(httpx.TransportError):
            if until():
                return True
        time.sleep(0.2)
    return False


def unavailable(response: httpx.Response) -> None:
    assert response.status_code == 503, response.text
    assert int(response.headers["retry-after"]) >= 1
    assert response.headers["content-type"].startswith("application/problem+json")


def cluster(action: str) -> None:
    versions = os.listdir("/etc/postgresql")
    subprocess.run(
        ["pg_ctlcluster", "--skip-systemctl-redirect", versions[0], "main", action]
        + (["-m", "fast"] if action == "stop" else []),
        check=True,
        capture_output=True,
        timeout=60,
    )


@pytest.fixture
def postgres_url(tmp_path: Path) -> Iterator[str]:
    with fresh_database_url("postgresql", tmp_path) as url:
        yield url


def _admin(statement: str) -> None:
    """One statement on a connection of its own (no pool: the cluster restarts between)."""
    engine = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT", poolclass=NullPool)
    try:
        with engine.connect() as connection:
            connection.execute(text(statement))
    finally:
        engine.dispose()


@pytest.fixture
def restarted_url() -> Iterator[str]:
    """A migrated schema of its own, like ``fresh_database_url``'s, that outlives a restart
    of the cluster."""
    try:
        _admin("SELECT 1")
    except OperationalError as exc:
        pytest.skip(f"PostgreSQL not reachable: {exc}")
    schema = f"lom_test_{secrets.token_hex(4)}"
    _admin(f'CREATE SCHEMA "{schema}"')
    url = make_url(PG_ADMIN_URL).update_query_dict({"options": f"-csearch_path={schema}"})
    rendered = url.render_as_string(hide_password=False)
    try:
        engine = make_engine(Settings(database_url=rendered))
        upgrade(engine)
        engine.dispose()
        yield rendered
    finally:
        _admin(f'DROP SCHEMA "{schema}" CASCADE')


def creates_a_node(base: str, headers: dict[str, str]) -> bool:
    response = httpx.post(f"{base}/api/v1/nodes", json=node(unique("away")), headers=headers)
    return response.status_code == 201


@pytest.mark.skipif(
    not Path("/etc/postgresql").is_dir() or os.geteuid() != 0,
    reason="stopping the cluster needs pg_ctlcluster, as root",
)
def test_a_running_server_answers_503_while_its_database_is_away_and_serves_after(
    restarted_url,
):
    with serving(restarted_url) as base:
        assert creates_a_node(base, base.headers)
        first = httpx.get(f"{base}/api/v1/nodes", headers=base.headers).json()
        stopped = False
        try:
            cluster("stop")
            stopped = True
            unavailable(httpx.get(f"{base}/api/v1/health", timeout=30))
            unavailable(httpx.get(f"{base}/api/v1/nodes", headers=base.headers, timeout=30))
            write = httpx.post(
                f"{base}/api/v1/nodes", json=node(unique("lost")), headers=base.headers, timeout=30
            )
            unavailable(write)
        finally:
            if stopped or not poll(lambda: _accepts(5432), 1):
                cluster("start")
        assert poll(lambda: httpx.get(f"{base}/api/v1/health").status_code == 200, COMEBACK_S), (
            "the server did not serve again once PostgreSQL was back"
        )
        assert poll(lambda: creates_a_node(base, base.headers), COMEBACK_S)
        after = httpx.get(f"{base}/api/v1/nodes", headers=base.headers).json()
        assert len(after["items"]) == len(first["items"]) + 1  # the refused write left nothing
        assert base.process.poll() is None


def _accepts(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Relay:
    """A loopback TCP relay to ``target``: refused until :meth:`open`, then forwarding."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.port = _free_port()
        self._listener: socket.socket | None = None
        self._sockets: list[socket.socket] = []
        self._closed = threading.Event()

    def open(self) -> None:
        listener = socket.create_server(("127.0.0.1", self.port))
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def _accept(self, listener: socket.socket) -> None:
        while not self._closed.is_set():
            try:
                client, _ = listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(self.target)
            self._sockets += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(source: socket.socket, sink: socket.socket) -> None:
        with suppress(OSError):
            while data := source.recv(65536):
                sink.sendall(data)
        with suppress(OSError):
            sink.shutdown(socket.SHUT_WR)

    def close(self) -> None:
        self._closed.set()
        for s in [*self._sockets, *([self._listener] if self._listener else [])]:
            with suppress(OSError):
                s.close()


@contextmanager
def started_without_database(url: str, port: int, **env: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = subprocess.Popen(
        [
            *(sys.executable, "-c", "from api.cli import app; app()", "serve"),
            *("--host", "127.0.0.1", "--port", str(port)),
        ],
        env={
            **os.environ,
            "LOM_DATABASE_URL": url,
            "LOM_RATE_PER_S": "0",
            "LOM_ANONYMOUS_RATE_PER_S": "0",
            "LOM_LOG_LEVEL": "warning",
            "LOM_ACCESS_LOG": "false",
            **env,
        },
        stdout=subprocess.DEVNULL,
    )
    try:
        yield proc
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_server_starts_without_its_database_and_connects_when_it_comes(postgres_url):
    real = make_url(postgres_url)
    relay = Relay((real.host or "127.0.0.1", real.port or 5432))
    away = real.set(host="127.0.0.1", port=relay.port).render_as_string(hide_password=False)
    headers = {"Authorization": f"Bearer {admin_token(postgres_url)}"}
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    try:
        with started_without_database(away, port, LOM_DATABASE_RETRY_MAX_S="0.5") as proc:
            assert poll(lambda: httpx.get(f"{base}/api/v1/health").status_code == 503, 30), (
                "the server did not start and answer while its database was away"
            )
            unavailable(httpx.get(f"{base}/api/v1/health"))
            unavailable(httpx.get(f"{base}/api/v1/nodes", headers=headers))
            unavailable(httpx.post(f"{base}/api/v1/nodes", json=node(), headers=headers))
            time.sleep(1.5)  # a few attempts fail meanwhile: it keeps trying, it does not exit
            assert proc.poll() is None

            relay.open()

            assert poll(lambda: httpx.get(f"{base}/api/v1/health").status_code == 200, COMEBACK_S)
            created = httpx.post(f"{base}/api/v1/nodes", json=node(unique("came")), headers=headers)
            assert created.status_code == 201, created.text
            read = httpx.get(f"{base}/api/v1/nodes/{created.json()['id']}", headers=headers)
            assert read.status_code == 200
            assert read.headers["etag"]
    finally:
        relay.close()
