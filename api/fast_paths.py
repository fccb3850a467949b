"""The requests clients repeat by the thousand, answered before FastAPI's routing.

Measured with bench/lom_read.py and bench/transfer.py: FastAPI's routing,
dependency solving and worker-thread hops cost from 100 µs to over 2 ms a
request, several times the work itself, which held these routes to a
fraction of a bare Starlette app's rate.  This pure ASGI middleware answers

* ``GET|HEAD /nodes/{id}`` and ``/nodes/{id}/lom`` (node documents),
* ``GET|HEAD /nodes/{id}/files/{index}`` (downloads, ranges included),
* ``GET .../files/{index}/sessions/{sid}/slices/{n}`` (transfer slices),
* ``POST .../files/{index}/sessions/{sid}/ack`` (a window acknowledged),
* ``GET|HEAD /robots/{site}/scene.{format}`` (a robot's posed scene; on a
  SQLite file only, where it is read and rendered on the loop)

directly; everything else goes on to the app, and so does any of these
whose path parameters or body are not well formed, so that the app's own
validation answers it.  The FastAPI declarations of these routes stay: they
document them in OpenAPI and call the same functions, which take the caller
:class:`~api.auth.Authenticate` found: a slice or an acknowledgement is its
session's opener's alone here as there.
"""

from __future__ import annotations

import re
from typing import cast

from pydantic import ValidationError
from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api import document_responses, downloads, errors
from api.auth import principal_of
from api.deps import parse_etags, services_of
from api.responses import matches, not_modified
from lom.access import Scope as Grant
from lom.file_transfer import Ack
from lom.files import MAX_INDEX
from lom.types import NODE_ID_PATTERN
from sim_bridge import posing
from storage.runtime.loop.robots import SiteStore
from storage.types import utcnow

_NODE_ID = re.compile(NODE_ID_PATTERN)
_SESSION_ID = re.compile(r"[0-9a-f]{32}")
_MAX_SLICE_NUMBER = 2**31 - 1
_MAX_ACK_BYTES = 1024
"""A longer acknowledgement is left to the app, which applies the body limit."""
ROUTES_SCOPE = Grant.read
"""The scope every route these paths stand in for requires (tests/api/test_fast_paths.py
holds each route's declaration to it)."""


def _routed(scope: Scope) -> bool:
    """Whether the router must answer: for a caller limited to some nodes (the routes check
    what it reaches), one without the routes' scope (they refuse it), or none known."""
    principal = scope.get("state", {}).get("principal")
    return principal is None or bool(principal.limited) or not principal.has(ROUTES_SCOPE)


class FastPaths:
    """ASGI middleware serving the hot reads with the app's services."""

    def __init__(self, app: ASGIApp, prefix: str) -> None:
        self.app = app
        self.nodes = f"{prefix}/nodes/"
        self.robots = f"{prefix}/robots/"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] not in ("GET", "HEAD", "POST")
            or _routed(scope)
        ):
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        if path.startswith(self.robots) and scope["method"] != "POST":
            await self._scene(scope, receive, send, path[len(self.robots) :])
            return
        if not path.startswith(self.nodes):
            await self.app(scope, receive, send)
            return
        if scope["query_string"]:  # none of these takes one: the route says what is wrong
            await self.app(scope, receive, send)
            return
        parts = path[len(self.nodes) :].split("/")
        if scope["method"] == "POST":
            await self._post(scope, receive, send, parts)
            return
        request = Request(scope, receive)
        try:
            response = await self._answer(request, parts)
        except errors.HANDLED as exc:
            response = await errors.handle(request, exc)
        if response is None:
            await self.app(scope, receive, send)
            return
        await response(scope, receive, send)

    async def _scene(self, scope: Scope, receive: Receive, send: Send, rest: str) -> None:
        request = Request(scope, receive)
        store = services_of(request.app).site_store
        site, _, leaf = rest.partition("/")
        fmt = leaf.removeprefix("scene.")
        query = request.query_params
        mode = query.get("pose", "current")
        if (
            store is None
            or not site
            or not leaf.startswith("scene.")
            or fmt not in posing.SCENE_FORMATS  # a baked export is too slow for the loop
            or mode not in posing.MODES
            or any(key != "pose" for key in query)
            or len(query.getlist("pose")) > 1
        ):
            await self.app(scope, receive, send)
            return
        try:
            response = await _scene_response(request, store, site, fmt, mode)
        except errors.HANDLED as exc:
            response = await errors.handle(request, exc)
        if response is None:  # not packed yet: the route packs it on a worker thread
            await self.app(scope, receive, send)
            return
        await response(scope, receive, send)

    async def _post(self, scope: Scope, receive: Receive, send: Send, parts: list[str]) -> None:
        """A window's acknowledgement; any other POST, or one not well formed, goes on."""
        target = _session_target(parts, "ack", 6)
        request = Request(scope, receive)
        media = request.headers.get("content-type", "").split(";")[0].strip().lower()
        declared = request.headers.get("content-length", "")
        # anything but plain digits is the app's to refuse (api.limits.header_int)
        if target is None or media != "application/json" or not _plain_digits(declared, 10):
            await self.app(scope, receive, send)
            return
        if int(declared) > _MAX_ACK_BYTES:
            await self.app(scope, receive, send)
            return
        body = await request.body()
        try:
            ack = Ack.model_validate_json(body)
        except ValidationError:
            ack = None
        if ack is None:
            await self.app(scope, _replay(body), send)
            return
        node_id, index, sid, _ = target
        try:
            response = await downloads.ack_response(
                services_of(request.app).acks,
                principal_of(request),
                node_id,
                index,
                sid,
                ack,
                utcnow(),
            )
        except errors.HANDLED as exc:
            response = await errors.handle(request, exc)
        await response(scope, receive, send)

    async def _answer(self, request: Request, parts: list[str]) -> Response | None:
        """The response, or None when the app should answer."""
        node_id = parts[0]
        if not node_id:
            return None
        if len(parts) <= 2:
            if len(parts) == 2 and parts[1] != "lom":
                return None
            if not _NODE_ID.fullmatch(node_id):
                return None  # the app's validation says what is wrong
            etags = parse_etags(request.headers.get("if-none-match"), weak=True)
            part: document_responses.Part = "node" if len(parts) == 1 else "lom"
            source = services_of(request.app).documents
            return await document_responses.respond(source, node_id, etags, part)
        if parts[1] != "files" or not _NODE_ID.fullmatch(node_id):
            return None
        index = _path_int(parts[2], MAX_INDEX)
        if index is None:
            return None
        reads = services_of(request.app).file_reads
        if len(parts) == 3:
            return await downloads.respond(reads, node_id, index, request)
        target = _session_target(parts, "slices", 7)
        if target is None or request.method != "GET":
            return None
        _, _, sid, n = target
        return await downloads.slice_response(
            reads, principal_of(request), node_id, index, sid, n, utcnow()
        )


async def _scene_response(
    request: Request, store: SiteStore, site: str, fmt: str, mode: str
) -> Response | None:
    """The scene, a 304, or None when its meshes are not packed yet."""
    file_format = cast(posing.Format, fmt)
    pose = cast(posing.PoseMode, mode)
    tag, found = posing.scene_tag(store, site, file_format, pose)
    if matches(tag, parse_etags(request.headers.get("if-none-match"), weak=True)):
        return not_modified(tag)
    posed = posing.warm_scene(store, site, file_format, pose, found)
    if posed is None:
        return None
    stored = downloads.generated(posed, f"scene.{fmt}", request.url.path)
    return await downloads.serve(services_of(request.app).file_reads, stored, request)


def _session_target(parts: list[str], leaf: str, length: int) -> tuple[str, int, str, int] | None:
    """Node, file index, session id and slice number of ``.../sessions/{sid}/{leaf}[/{n}]``."""
    if len(parts) != length or parts[1:4:2] != ["files", "sessions"] or parts[5] != leaf:
        return None
    node_id, sid = parts[0], parts[4]
    index = _path_int(parts[2], MAX_INDEX)
    n = _path_int(parts[6], _MAX_SLICE_NUMBER) if length == 7 else 0
    if index is None or n is None or not _NODE_ID.fullmatch(node_id):
        return None
    if not _SESSION_ID.fullmatch(sid):
        return None
    return node_id, index, sid, n


def _replay(body: bytes) -> Receive:
    """A receive channel that hands the app the body this middleware already read."""
    sent = False

    async def receive() -> Message:
        nonlocal sent
        if sent:
            return {"type": "http.disconnect"}
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return receive


def _plain_digits(text: str, most_digits: int) -> bool:
    return text.isascii() and text.isdigit() and len(text) <= most_digits


def _path_int(text: str, most: int) -> int | None:
    """A path number as the routes declare it (0 to ``most``, ASCII digits), else None."""
    if not _plain_digits(text, 10):
        return None
    value = int(text)
    return value if value <= most else None
