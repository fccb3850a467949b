"""One router per resource, built by :func:`resource_router`: its routes are :class:`Route`."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from fastapi import APIRouter
from fastapi.routing import APIRoute
from starlette.routing import BaseRoute, Match
from starlette.types import Message, Receive, Scope, Send


class Route(APIRoute):
    """An :class:`~fastapi.routing.APIRoute` that answers ``HEAD`` wherever it answers ``GET``.

    RFC 9110 (section 9.3.2) asks a server to answer HEAD as it would GET, status
    and headers alike, with no content.  Starlette's own routes do; FastAPI's do not
    (405).  The endpoint runs as for GET and sees ``request.method == "HEAD"`` (so
    one that can skip reading its content does); the body it sends is dropped and
    a stream it starts ends as soon as its headers are out.  OpenAPI lists the GET.
    """

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        if _head_as_get(self, scope):
            return super().matches({**scope, "method": "GET"})
        return super().matches(scope)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not _head_as_get(self, scope):
            await super().handle(scope, receive, send)
            return
        sent = False

        async def headers_only(message: Message) -> None:
            nonlocal sent
            if sent:
                return
            if message["type"] == "http.response.body":
                message = {"type": "http.response.body", "body": b"", "more_body": False}
                sent = True
            await send(message)

        async def then_gone() -> Message:
            if sent:  # the answer is out: a stream listening for the client stops
                return {"type": "http.disconnect"}
            return await receive()

        await self.app(scope, then_gone, headers_only)


def _head_as_get(route: APIRoute, scope: Scope) -> bool:
    methods = route.methods or set()
    return (
        scope["type"] == "http"
        and scope["method"] == "HEAD"
        and "HEAD" not in methods
        and "GET" in methods
    )


def resource_router(**kwargs: Any) -> APIRouter:
    """An :class:`~fastapi.APIRouter` whose routes are :class:`Route`."""
    return APIRouter(route_class=Route, **kwargs)


METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")


def allowed(routes: Iterable[BaseRoute], scope: Scope) -> list[str]:
    """Every method some route answers at ``scope``'s path: a 405's ``Allow``.

    Starlette names the methods of the first route whose path matched, so
    ``DELETE /sims`` would say ``Allow: GET`` though ``POST /sims`` is there too.
    """
    routes = list(routes)
    return [
        method
        for method in METHODS
        if any(r.matches({**scope, "method": method})[0] is Match.FULL for r in routes)
    ]


def links(parameter: str, *operation_ids: str) -> dict[str, Any]:
    """OpenAPI links from a created resource's ``id`` to the operations on it: clients
    (and schemathesis' stateful tests) follow them from the 201 to what it made."""
    return {
        op: {"operationId": op, "parameters": {parameter: "$response.body#/id"}}
        for op in operation_ids
    }
