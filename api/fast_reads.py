"""The two reads viewers poll, ``GET /nodes/{id}`` and ``GET /nodes/{id}/lom``, as plain
Starlette routes placed ahead of FastAPI's.

Measured with bench/lom_read.py: FastAPI's routing and dependency solving
cost 100-170 µs a request, five times what the read itself costs, which
held these routes to a fifth of a bare Starlette app's rate.  The FastAPI
declarations in ``routes/nodes.py`` and ``routes/lom.py`` stay: they document
the routes in OpenAPI and call the same :func:`respond` as these.
"""

from __future__ import annotations

import re
from typing import Literal

from fastapi import FastAPI
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import Route

from api.deps import parse_etags
from api.responses import document, matches, not_modified
from lom.errors import Invalid
from lom.types import NODE_ID_PATTERN
from storage.documents import DocumentReader

_NODE_ID = re.compile(NODE_ID_PATTERN)
Part = Literal["node", "lom"]


async def respond(
    documents: DocumentReader, node_id: str, if_none_match: frozenset[str] | None, part: Part
) -> Response:
    """The node's document (or its LOM), or 304 when the client's copy is current."""
    found = await documents.get(node_id)
    if matches(found.etag, if_none_match):
        return not_modified(found.etag)
    return document(found.body if part == "node" else found.lom, found.etag)


def _endpoint(part: Part):  # type: ignore[no-untyped-def]
    async def endpoint(request: Request) -> Response:
        node_id = request.path_params["node_id"]
        if not _NODE_ID.fullmatch(node_id):
            raise Invalid(f"String should match pattern '{NODE_ID_PATTERN}'", loc=("node_id",))
        documents: DocumentReader = request.app.state.documents
        etags = parse_etags(request.headers.get("if-none-match"), weak=True)
        return await respond(documents, node_id, etags, part)

    return endpoint


def install(app: FastAPI, prefix: str) -> None:
    fast = [
        Route(f"{prefix}/nodes/{{node_id}}", _endpoint("node"), methods=["GET"]),
        Route(f"{prefix}/nodes/{{node_id}}/lom", _endpoint("lom"), methods=["GET"]),
    ]
    app.router.routes[0:0] = fast
