"""A real uvicorn, started once per test module, on a free loopback port."""

import os
import socket
import subprocess
import sys
import tempfile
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

STARTUP_SECONDS = 90
"""Generous: five people share two cores, and an import of the app alone can take 15 s."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Served(str):
    """A running server's base URL, with an admin token for it in ``headers``."""

    token: str
    process: subprocess.Popen[bytes]
    output: Path
    """The server's stdout, as a file."""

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
    """``lom serve`` (with ``workers``) over the database at ``url`` (and ``env``), on a free
    loopback port; its base URL while it runs.  Its stdout (the access log, when
    ``LOM_ACCESS_LOG=true`` is given) goes to the file ``base.output``."""
    port = _free_port()
    output = Path(tempfile.mkstemp(prefix="lom-serve-", suffix=".log")[1])
    with output.open("wb") as sink:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from api.cli import app; app()",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--workers",
                str(workers),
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
            stdout=sink,
        )
    base = Served(f"http://127.0.0.1:{port}")
    base.token = admin_token(url)
    base.process = proc
    base.output = output
    try:
        deadline = time.monotonic() + STARTUP_SECONDS
        while True:
            try:
                if httpx.get(f"{base}/api/v1/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail("lom serve did not come up")
            time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        output.unlink(missing_ok=True)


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
