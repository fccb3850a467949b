"""The peer for bench/lom_read.py: bare Starlette serving the same LOM bytes from memory.

Loaded once at start-up from the benchmark database, so a request costs only
routing and the response: the ceiling for any server in this process model.
"""

from __future__ import annotations

import os
import sqlite3

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import Route


def _load(path: str) -> dict[str, bytes]:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = con.execute("SELECT id, document, lom_offset FROM nodes")
        return {node_id: bytes(doc[offset:-1]) for node_id, doc, offset in rows}
    finally:
        con.close()


LOMS = _load(os.environ["BENCH_DB"])


async def lom(request: Request) -> Response:
    body = LOMS.get(request.path_params["node_id"])
    if body is None:
        return Response(status_code=404)
    return Response(body, media_type="application/json")


app = Starlette(routes=[Route("/api/v1/nodes/{node_id}/lom", lom)])
