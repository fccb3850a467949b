"""One router per resource, built by :func:`resource_router`: its routes are :class:`Route`."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import parse_qsl

from fastapi import APIRouter, Request
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from pydantic import BaseModel
from starlette.routing import BaseRoute, Match
from starlette.types import Message, Receive, Scope, Send

from lom.errors import Invalid, Issue


class Route(APIRoute):
    """An :class:`~fastapi.routing.APIRoute` that answers ``HEAD`` wherever it answers ``GET``
    and refuses query parameters it does not take.

    RFC 9110 (section 9.3.2) asks a server to answer HEAD as it would GET, status
    and headers alike, with no content.  Starlette's own routes do; FastAPI's do not
    (405).  The endpoint runs as for GET and sees ``request.method == "HEAD"`` (so
    one that can skip reading its content does); the body it sends is dropped and
    a stream it starts ends as soon as its headers are out.  OpenAPI lists the GET.

    FastAPI ignores a query parameter it was not told of, so ``/nodes?q=kind==place``
    answered every node and ``/history?since=`` started at the first revision: here
    it is a 422 naming it.  A route that takes parameters of any name (a mesh's joint
    angles) says so in OpenAPI, with a query parameter whose schema is an object.
    """

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        super().__init__(path, endpoint, **kwargs)
        self.query_names = frozenset(_query_names(self.dependant))
        extra = (self.openapi_extra or {}).get("parameters", ())
        self.any_query = any(
            p.get("in") == "query" and p.get("schema", {}).get("type") == "object" for p in extra
        )

    def unknown_query(self, scope: Scope) -> list[str]:
        """The query parameters in ``scope`` this route does not take, in order."""
        if self.any_query or not scope.get("query_string"):
            return []
        names = dict.fromkeys(
            k for k, _ in parse_qsl(scope["query_string"].decode("latin-1"), keep_blank_values=True)
        )
        return [name for name in names if name not in self.query_names]

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        if _head_as_get(self, scope):
            return super().matches({**scope, "method": "GET"})
        return super().matches(scope)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        unknown = self.unknown_query(scope) if scope["type"] == "http" else []
        if unknown:
            more = f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""
            raise Invalid(
                f"{unknown[0]}: not a query parameter of this operation{more}",
                issues=[
                    Issue((n,), "not a query parameter of this operation", "query") for n in unknown
                ],
            )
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


NOT_TAKEN = "not a query parameter of this operation"


def _query_names(dependant: Dependant) -> set[str]:
    """The query parameters ``dependant`` and its dependencies take, by the name sent."""
    names: set[str] = set()
    for field in dependant.query_params:
        model = field.field_info.annotation
        if isinstance(model, type) and issubclass(model, BaseModel):  # a model of parameters
            names |= {f.alias or name for name, f in model.model_fields.items()}
        else:
            names.add(field.alias)
    for dependency in dependant.dependencies:
        names |= _query_names(dependency)
    return names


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


def location(request: Request, route: str, **params: Any) -> str:
    """The path of what ``route`` (a route function's name) answers for, made by the router:
    where a 201 says the new resource is."""
    return str(request.app.url_path_for(route, **params))


def links(parameter: str, *operation_ids: str) -> dict[str, Any]:
    """OpenAPI links from a created resource's ``id`` to the operations on it: clients
    (and schemathesis' stateful tests) follow them from the 201 to what it made."""
    return {
        op: {"operationId": op, "parameters": {parameter: "$response.body#/id"}}
        for op in operation_ids
    }
