"""Starting the servers a benchmark compares: one uvicorn worker each, on a free port."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
STARTUP_SECONDS = 120
UNLIMITED = {
    "LOM_RATE_PER_S": "0",
    "LOM_ANONYMOUS_RATE_PER_S": "0",
    "LOM_ANONYMOUS_MAX_TRANSFERS": "1000000",
    "LOM_ANONYMOUS_MAX_AGENT_JOBS": "1000000",
}
"""A bench's clients all come from one address, as fast as they can: no rate or quota."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def admin_token(database_url: str) -> str:
    """A fresh admin token in the database a benchmark serves (writes need one)."""
    from lom.access import Scope, TokenCreate
    from storage import tokens
    from storage.config import Settings
    from storage.db import Database
    from storage.types import utcnow

    database = Database.open(Settings(database_url=database_url))
    try:
        with database.write() as s:
            spec = TokenCreate(name="bench", scopes=[Scope.admin])
            return tokens.create(s, spec, utcnow()).token
    finally:
        database.dispose()


def start(
    target: list[str], env: dict[str, str], probe: str
) -> tuple[subprocess.Popen[bytes], str]:
    """uvicorn serving ``target``, once ``probe`` answers; returns the process and base URL.

    The per-token rate limit is off unless ``env`` sets it: a benchmark is one
    client asking as fast as it can, which is what the limit exists to stop."""
    port = free_port()
    proc = subprocess.Popen(
        [
            str(BIN / "uvicorn"),
            *target,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
            "--no-access-log",
            "--log-level",
            "warning",
        ],
        env={**os.environ, **UNLIMITED, **env},
        cwd=ROOT,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + STARTUP_SECONDS
    while time.monotonic() < deadline:
        try:
            httpx.get(base + probe, timeout=5)
            return proc, base
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"{target} did not start")


@contextmanager
def lom_server(env: dict[str, str]) -> Iterator[str]:
    """The LOM server (one uvicorn worker) over ``env``'s database, once it answers
    ``/health``: its base URL, the server stopped afterwards."""
    proc, base = start(["api.main:create_app", "--factory"], env, "/api/v1/health")
    try:
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=30)
