"""Responses that carry an already-rendered JSON document and its validator, or stream one
that is rendered as it goes."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator, Generator
from typing import Any
from urllib.parse import urlencode

from anyio import CancelScope, to_thread
from starlette.requests import Request
from starlette.responses import Response, StreamingResponse

from lom.file_transfer import FileStatusBody
from lom.pages import CURSOR_FIELD, Page

JSON = "application/json"


def document(
    body: bytes, tag: str | None = None, *, status: int = 200, headers: dict[str, str] | None = None
) -> Response:
    all_headers = dict(headers or {})
    if tag is not None:
        all_headers["ETag"] = f'"{tag}"'
    return Response(body, status_code=status, media_type=JSON, headers=all_headers)


def json_body(
    value: Any, tag: str | None = None, *, status: int = 200, headers: dict[str, str] | None = None
) -> Response:
    return document(
        json.dumps(value, separators=(",", ":")).encode(), tag, status=status, headers=headers
    )


def page(request: Request, found: Page) -> Response:
    """A page of a list, with its :func:`next_link`."""
    return document(found.model_dump_json().encode(), headers=next_link(request, found))


def next_link(request: Request, found: Page) -> dict[str, str]:
    """``Link: <...>; rel="next"`` (RFC 8288) when there is more: the request's own URL
    with ``cursor`` set to the page's ``next_cursor``."""
    return link_to(request, found.next_cursor)


def link_to(request: Request, cursor: str | None) -> dict[str, str]:
    """The ``Link: rel="next"`` header of an answer that goes on at ``cursor`` (none: {})."""
    if cursor is None:
        return {}
    query = urlencode({**request.query_params, CURSOR_FIELD: cursor})
    return {"Link": f'<{request.url.path}?{query}>; rel="next"'}


def file_status(
    body: FileStatusBody, status: int = 200, headers: dict[str, str] | None = None
) -> Response:
    """A transfer session's status: one client's state, never cached."""
    return json_body(
        body.model_dump(mode="json"),
        status=status,
        headers={"Cache-Control": "no-store", **(headers or {})},
    )


def not_modified(tag: str) -> Response:
    return Response(status_code=304, headers={"ETag": f'"{tag}"'})


def matches(tag: str, candidates: frozenset[str] | None) -> bool:
    return candidates is not None and ("*" in candidates or tag in candidates)


def streamed(chunks: Generator[bytes, None, None], media_type: str = JSON) -> StreamingResponse:
    """Stream what ``chunks`` renders, each piece made in a worker thread.

    Starlette does the same for a plain iterator, but a client that leaves halfway
    leaves the generator open, holding what it holds (a database snapshot), until
    the garbage collector closes it on whatever thread.  Here it is closed at once,
    in a worker thread, before the response ends.
    """

    async def pieces() -> AsyncIterator[bytes]:
        try:
            while (piece := await to_thread.run_sync(next, chunks, None)) is not None:
                yield piece
        finally:
            with CancelScope(shield=True):
                await to_thread.run_sync(chunks.close)

    return StreamingResponse(pieces(), media_type=media_type)
