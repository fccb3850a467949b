"""RFC 9457 problem details: the one body every error response carries."""

from __future__ import annotations

import json
from collections.abc import Sequence
from http import HTTPStatus
from typing import Any

from pydantic import BaseModel, ConfigDict, Field
from starlette.responses import Response

from api.openapi import component
from api.prefix import API_PREFIX
from lom.errors import Issue, Loc, LomError

PROBLEM_JSON = "application/problem+json"


def field_name(loc: Loc) -> str:
    """``("lom", "adjacency", "edges", 2, "to")`` -> ``lom.adjacency.edges[2].to``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def pointer(loc: Loc) -> str:
    """RFC 6901 JSON pointer into the request body, as RFC 9457's examples use."""
    return "#/" + "/".join(str(p).replace("~", "~0").replace("/", "~1") for p in loc)


PROBLEM_TYPES = f"{API_PREFIX}/problems/"
"""Where each of our problem types is documented (``GET /problems/{slug}``)."""


def problem_type(kind: type[LomError] | None) -> str:
    """``kind``'s problem ``type`` URI; ``about:blank`` for a bare HTTP status."""
    return "about:blank" if kind is None else PROBLEM_TYPES + kind.slug


def title_of(kind: type[LomError] | None, status: int) -> str:
    """A problem's title: its kind's, or, for ``about:blank``, the status phrase (RFC 9457
    section 4.2.1 asks exactly that of ``about:blank``)."""
    if kind is not None:
        return kind.title
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def problem(
    status: int,
    detail: str,
    *,
    kind: type[LomError] | None = None,
    issues: Sequence[Issue] = (),
    instance: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> Response:
    """An RFC 9457 answer: of ``kind`` (one of ours), or of the bare ``status`` when None."""
    body = problem_body(status, detail, kind=kind, issues=issues, instance=instance)
    body.update(extra)
    return Response(
        json.dumps(body).encode(), status_code=status, media_type=PROBLEM_JSON, headers=headers
    )


def problem_body(
    status: int,
    detail: str,
    *,
    kind: type[LomError] | None = None,
    issues: Sequence[Issue] = (),
    instance: str | None = None,
) -> dict[str, Any]:
    """An RFC 9457 problem as a dict: for answers that are not HTTP (the MQTT bridge)."""
    body: dict[str, Any] = {
        "type": problem_type(kind),
        "title": title_of(kind, status),
        "status": status,
        "detail": detail,
    }
    if instance is not None:
        body["instance"] = instance
    if issues:
        body["field"] = field_name(issues[0].loc)
        body["errors"] = [_error(i) for i in issues]
    return body


def _error(issue: Issue) -> dict[str, str]:
    """A body field is named with a JSON ``pointer`` into the body (as RFC 9457's examples
    do); a query parameter, header or path segment with ``in``, as OpenAPI says where a
    parameter is: a pointer names only what is in the document it points into."""
    where = {"pointer": pointer(issue.loc)} if issue.part == "body" else {"in": issue.part}
    return {"field": field_name(issue.loc), **where, "detail": issue.message}


class Problem(BaseModel):
    """The body of every error answer (RFC 9457), as OpenAPI documents it."""

    model_config = ConfigDict(extra="allow")  # members a problem adds: file_status, cut_off_by …

    type: str = Field(
        "about:blank",
        description="One of ours, documented at its URI (GET /api/v1/problems/{slug}), or "
        "about:blank with the status phrase as its title",
    )
    title: str
    status: int
    detail: str
    instance: str | None = None
    field: str | None = None
    errors: list[dict[str, str]] | None = None
    """One per offending field: its ``field``, its ``detail``, and a JSON ``pointer`` into the
    body or, for a query parameter, header or path segment, ``in`` (query, header, path)."""


def _documented(description: str) -> dict[str, Any]:
    return {"description": description, "content": {PROBLEM_JSON: {"schema": component(Problem)}}}


ERRORS: dict[int | str, dict[str, Any]] = {
    "4XX": _documented("The request cannot be answered as asked: the problem says why"),
    "5XX": _documented("The server could not answer now (503: retry after Retry-After)"),
}
"""Documented on every operation, so a client (or schemathesis) knows every error's shape."""
