"""One router per resource."""

from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import APIRouter

F = TypeVar("F", bound=Callable[..., Any])


def get_and_head(router: APIRouter, path: str, **kwargs: Any) -> Callable[[F], F]:
    """Declare ``path`` for GET and HEAD as two operations: one route with both methods
    gives OpenAPI one operation id twice, which clients generated from it trip over."""

    def register(endpoint: F) -> F:
        for method in ("GET", "HEAD"):
            router.add_api_route(path, endpoint, methods=[method], **kwargs)
        return endpoint

    return register


def links(parameter: str, *operation_ids: str) -> dict[str, Any]:
    """OpenAPI links from a created resource's ``id`` to the operations on it: clients
    (and schemathesis' stateful tests) follow them from the 201 to what it made."""
    return {
        op: {"operationId": op, "parameters": {parameter: "$response.body#/id"}}
        for op in operation_ids
    }
