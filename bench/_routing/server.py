"""A ``lom serve`` over a database, and the two requests the phases ask of it: a route and
the state of the route graph."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Any

import httpx

from bench._servers import BIN, free_port


def serve(db: Path, work: Path) -> tuple[subprocess.Popen[bytes], str, Path]:
    """``lom serve`` over ``db`` on a free port, once it answers; the process, URL and log."""
    port = free_port()
    log = work / "server.log"
    env = {
        **os.environ,
        "LOM_DATABASE_URL": f"sqlite:///{db}",
        "LOM_LOG_LEVEL": "warning",
        "LOM_RATE_PER_S": "0",  # one client as fast as it can: what the limit stops
        "LOM_ANONYMOUS_RATE_PER_S": "0",
    }
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [str(BIN / "lom"), "serve", "--host", "127.0.0.1", "--port", str(port)],
            env=env,
            cwd=work,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"lom serve exited:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(base + "/api/v1/health", timeout=5).status_code == 200:
                return proc, base, log
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit("lom serve did not start")


def route(api: httpx.Client, s: str, t: str, **params: Any) -> tuple[float, httpx.Response]:
    started = time.perf_counter()
    got = api.get("/routes", params={"from": s, "to": t, **params})
    return time.perf_counter() - started, got


def graph_status(api: httpx.Client) -> dict[str, Any] | None:
    """``GET /routes/graph`` (revision, size, landmarks ready and wanted), when served."""
    got = api.get("/routes/graph")
    if got.status_code != 200:
        return None
    found: dict[str, Any] = got.json()
    return found if "landmarks_wanted" in found else None
