"""Every error becomes a problem+json response here, and nowhere else.

Domain errors map by class (most specific first, through the MRO);
validation errors from FastAPI and pydantic keep the path of the offending
field.  Paths are relative to the request body: a route that validates a
sub-document of the node sets ``request.state.loc_root`` and the prefix is
stripped.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response

from api import hygiene
from api.deps import SAFE_METHODS
from api.problems import field_name, problem
from api.routes import allowed
from lom import errors
from lom.errors import Issue, Loc, Part

STATUS: dict[type[errors.LomError], int] = {
    errors.Malformed: 400,
    errors.BadRequest: 400,
    errors.NotFound: 404,
    errors.Invalid: 422,
    errors.Conflict: 409,
    errors.PreconditionFailed: 412,
    errors.Gone: 410,
    errors.OutOfRange: 416,
    errors.TooLarge: 413,
    errors.ChecksumMismatch: 460,  # tus 1.0.0, checksum extension
    errors.Unauthenticated: 401,
    errors.Forbidden: 403,
    errors.TooMany: 429,
    errors.Unavailable: 503,
    # a work limit is the request's own (it fails alike on any server: ask less); a time
    # limit depends on the load (the same request may pass later: 503 and Retry-After)
    errors.OverBudget: 422,
    errors.OutOfTime: 503,
}
_REQUEST_PARTS: dict[str, Part] = {
    "body": "body",
    "query": "query",
    "path": "path",
    "header": "header",
    "cookie": "header",
}
"""FastAPI's first ``loc`` member: where in the request the field is."""


def status_for(exc: errors.LomError) -> int:
    return status_of(type(exc))


def status_of(kind: type[errors.LomError]) -> int:
    """The HTTP status a problem of ``kind`` answers with."""
    for cls in kind.__mro__:
        if cls in STATUS:
            return STATUS[cls]
    return 500


def _relative(request: Request, loc: Loc) -> Loc:
    root: Loc = getattr(request.state, "loc_root", ())
    if root and loc[: len(root)] == root:
        return loc[len(root) :]
    return loc


async def lom_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, errors.LomError)
    issues = [
        _placed(request, Issue(_relative(request, i.loc), i.message, i.part)) for i in exc.issues
    ]
    status = status_for(exc)
    return problem(
        status,
        exc.message,
        kind=type(exc),
        issues=issues,
        instance=request.url.path,
        headers=headers_for(exc, status),
        **exc.extra,
    )


def _placed(request: Request, issue: Issue) -> Issue:
    """A read has no body, so a field its error names is a query parameter it sent or else a
    path segment (the domain names ``from`` or ``index`` without knowing how they came)."""
    if issue.part != "body" or request.method not in SAFE_METHODS or not issue.loc:
        return issue
    part: Part = "query" if issue.loc[0] in request.query_params else "path"
    return Issue(issue.loc, issue.message, part)


def headers_for(exc: errors.LomError, status: int) -> dict[str, str] | None:
    if status == 401:  # RFC 6750, 3: how to authenticate
        return {"WWW-Authenticate": 'Bearer realm="lom"'}
    if isinstance(exc, errors.RateLimited):
        return {"Retry-After": str(exc.retry_after_s)}
    if status in (429, 503):  # a quota frees, a server quietens: ask again in a second
        return {"Retry-After": "1"}
    return None


def _issues(request: Request, details: Sequence[Any], *, strip_part: bool) -> list[Issue]:
    out = []
    for d in details:
        loc = tuple(d.get("loc", ()))
        part: Part = "body"
        if strip_part and loc and loc[0] in _REQUEST_PARTS:
            part = _REQUEST_PARTS[loc[0]]
            loc = loc[1:]
        out.append(Issue(_relative(request, loc), d.get("msg", "invalid"), part))
    return out


async def request_validation_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    details = list(exc.errors())
    if any(d.get("type") == "json_invalid" for d in details):
        ctx = details[0].get("ctx", {})
        return problem(
            400,
            f"the body is not JSON: {ctx.get('error', '')}".strip(),
            kind=errors.Malformed,
            instance=request.url.path,
        )
    issues = _issues(request, details, strip_part=True)
    where = {d.get("loc", ("body",))[0] for d in details}
    return problem(
        422,
        _detail(issues, where, "invalid request"),
        kind=errors.Invalid,
        issues=issues,
        instance=request.url.path,
    )


async def validation_error(request: Request, exc: Exception) -> Response:
    """A document assembled by a service (after a merge patch, say) failed validation."""
    assert isinstance(exc, ValidationError)
    issues = _issues(request, exc.errors(), strip_part=False)
    return problem(
        422,
        _detail(issues, {"body"}, "invalid value"),
        kind=errors.Invalid,
        issues=issues,
        instance=request.url.path,
    )


def _detail(issues: Sequence[Issue], where: set[Any], fallback: str) -> str:
    if not issues:
        return fallback
    first = issues[0]
    name = field_name(first.loc) or next(iter(where), "body")
    more = f" (and {len(issues) - 1} more)" if len(issues) > 1 else ""
    return f"{name}: {first.message}{more}"


async def http_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    headers = dict(exc.headers or {})
    if exc.status_code == 304:
        return Response(status_code=304, headers=headers)
    if exc.status_code == 405:  # every method the path answers, not one route's
        headers["Allow"] = ", ".join(allowed(request.app.router.routes, request.scope))
    return problem(
        exc.status_code,
        str(exc.detail),
        instance=request.url.path,
        headers=headers or None,
    )


# Constraint (PostgreSQL name, or SQLite "table.column") -> the field it guards.
CONSTRAINT_FIELDS = {
    "nodes_id_key": "id",
    "nodes.id": "id",
    "nodes_neuron_id_key": "neuron_id",
    "nodes.neuron_id": "neuron_id",
    "static_features_guid_key": "guid",
    "static_features.guid": "guid",
    "tags_tag_key": "tag",
    "tags.tag": "tag",
}


async def integrity_error(request: Request, exc: Exception) -> Response:
    """A uniqueness or reference rule the checks passed was broken by a concurrent write."""
    assert isinstance(exc, IntegrityError)
    constraint = getattr(getattr(exc.orig, "diag", None), "constraint_name", None) or ""
    message = str(exc.orig)
    field = CONSTRAINT_FIELDS.get(constraint) or next(
        (f for key, f in CONSTRAINT_FIELDS.items() if "." in key and message.endswith(key)), None
    )
    detail = (
        "another request wrote a conflicting change at the same moment; "
        "read the current state and try again"
    )
    issues = [Issue((field,), detail)] if field else []
    return problem(409, detail, kind=errors.Conflict, issues=issues, instance=request.url.path)


async def unavailable(request: Request, exc: Exception) -> Response:
    """The database is locked, deadlocked, busy or gone: a retry later may well succeed."""
    return problem(
        503,
        kind=errors.Unavailable,
        detail=f"the database could not serve this request now ({type(exc).__name__}); retry",
        instance=request.url.path,
        headers={"Retry-After": "1"},
    )


async def unstorable(request: Request, exc: Exception) -> Response:
    """A value the database refuses (it slipped past validation)."""
    return problem(
        422,
        "a value in the request cannot be stored",
        kind=errors.Invalid,
        instance=request.url.path,
    )


async def internal_error(request: Request, exc: Exception) -> Response:
    """Anything else is a bug: say so in the same shape, never the traceback (the server log
    has it), with the request id that finds it there.

    Starlette sends this answer from outside every middleware, so it carries the
    hygiene headers itself.
    """
    request_id = getattr(request.state, "request_id", None)
    return problem(
        500,
        "the server failed to handle this request",
        instance=request.url.path,
        headers=hygiene.headers_for(request.url.path, request_id),
        request_id=request_id,
    )


Handler = Callable[[Request, Exception], Awaitable[Response]]
HANDLERS: tuple[tuple[type[Exception], Handler], ...] = (
    (errors.LomError, lom_error),
    (RequestValidationError, request_validation_error),
    (ValidationError, validation_error),
    (StarletteHTTPException, http_error),
    (IntegrityError, integrity_error),
    (DataError, unstorable),
    (OperationalError, unavailable),
    (sqlite3.OperationalError, unavailable),  # from the connections used on the event loop
)
HANDLED = tuple(kind for kind, _ in HANDLERS)
"""The exceptions that have a response of their own; anything else is a 500."""


async def handle(request: Request, exc: Exception) -> Response:
    """The response for ``exc``, for code that answers ahead of the app (``api.fast_paths``)."""
    for kind, handler in HANDLERS:
        if isinstance(exc, kind):
            return await handler(request, exc)
    return await internal_error(request, exc)


def register(app: FastAPI) -> None:
    for kind, handler in HANDLERS:
        app.add_exception_handler(kind, handler)
    app.add_exception_handler(Exception, internal_error)
