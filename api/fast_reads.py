"""The two reads viewers poll, ``GET /nodes/{id}`` and ``GET /nodes/{id}/lom``, answered
before FastAPI's routing.

Measured with bench/lom_read.py: FastAPI's routing, dependency solving and
per-request middleware cost 100-170 µs, five times the read itself, which
held these routes to a fifth of a bare Starlette app's rate.  This pure ASGI
middleware answers them directly; everything else, and any path it does not
recognise, goes on to the app.  The FastAPI declarations in
``routes/nodes.py`` and ``routes/lom.py`` stay: they document the routes in
OpenAPI and call the same :func:`respond`.
"""

from __future__ import annotations

import re
from typing import Literal

from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp, Receive, Scope, Send

from api import errors
from api.deps import parse_etags
from api.responses import document, matches, not_modified
from lom.errors import Invalid, LomError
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


class FastReads:
    """ASGI middleware serving the two hot reads from ``app.state.documents``."""

    def __init__(self, app: ASGIApp, prefix: str) -> None:
        self.app = app
        self.nodes = f"{prefix}/nodes/"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        target = self._target(scope)
        if target is None:
            await self.app(scope, receive, send)
            return
        node_id, part = target
        request = Request(scope, receive)
        try:
            if not _NODE_ID.fullmatch(node_id):
                raise Invalid(f"String should match pattern '{NODE_ID_PATTERN}'", loc=("node_id",))
            etags = parse_etags(request.headers.get("if-none-match"), weak=True)
            response = await respond(request.app.state.documents, node_id, etags, part)
        except LomError as exc:
            response = await errors.lom_error(request, exc)
        await response(scope, receive, send)

    def _target(self, scope: Scope) -> tuple[str, Part] | None:
        if scope["type"] != "http" or scope["method"] not in ("GET", "HEAD"):
            return None
        path: str = scope["path"]
        if not path.startswith(self.nodes):
            return None
        rest = path[len(self.nodes) :]
        if "/" not in rest:
            return (rest, "node") if rest else None
        node_id, _, tail = rest.partition("/")
        return (node_id, "lom") if tail == "lom" and node_id else None
