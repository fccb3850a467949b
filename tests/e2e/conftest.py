"""A real uvicorn, started once per test module, on a free loopback port."""

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from typer.testing import CliRunner

from api.cli import app as cli
from lom.access import Scope
from storage.config import Settings, get_settings
from storage.db import Database
from tests.conftest import fresh_database_url, make_token

STARTUP_SECONDS = 30


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Served(str):
    """A running server's base URL, with an admin token for it in ``headers``."""

    token: str
    process: subprocess.Popen[bytes]

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


def admin_token(url: str) -> str:
    """A fresh admin token in the database at ``url``."""
    database = Database.open(Settings(database_url=url))
    try:
        return make_token(database, "e2e admin", [Scope.admin])
    finally:
        database.dispose()


@contextmanager
def serving(url: str, *, workers: int = 1, **env: str) -> Iterator[Served]:
    """A uvicorn process (with ``workers``) over the database at ``url`` (and ``env``); its
    base URL while it runs."""
    port = _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "api.main:create_app",
            "--factory",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--log-level",
            "warning",
            *(["--workers", str(workers)] if workers > 1 else []),
        ],
        env={**os.environ, "LOM_DATABASE_URL": url, "LOM_RATE_PER_S": "0", **env},
    )
    base = Served(f"http://127.0.0.1:{port}")
    base.token = admin_token(url)
    base.process = proc
    try:
        deadline = time.monotonic() + STARTUP_SECONDS
        while True:
            try:
                if httpx.get(f"{base}/api/v1/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail("uvicorn did not come up")
            time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@contextmanager
def seeded_database(backend: str, tmp: Path) -> Iterator[str]:
    """A fresh database holding the ELMA demo, seeded through the CLI."""
    with fresh_database_url(backend, tmp) as url:
        os.environ["LOM_DATABASE_URL"] = url
        get_settings.cache_clear()
        try:
            assert CliRunner().invoke(cli, ["seed", "elma", "--robots", "2"]).exit_code == 0
        finally:
            del os.environ["LOM_DATABASE_URL"]
            get_settings.cache_clear()
        yield url


@pytest.fixture(scope="module")
def server(backend, tmp_path_factory):
    with seeded_database(backend, tmp_path_factory.mktemp("e2e")) as url, serving(url) as base:
        yield base


@pytest.fixture(scope="module")
def two_servers(backend, tmp_path_factory):
    """Two processes over one database, as behind a load balancer."""
    with (
        seeded_database(backend, tmp_path_factory.mktemp("e2e2")) as url,
        serving(url) as one,
        serving(url) as two,
    ):
        yield one, two
