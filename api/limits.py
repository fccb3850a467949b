"""How much a request may send: a body limit for every route, by what the route takes,
a nesting bound for every JSON body, and the one parser of integer headers.

A file (``PUT .../files/{index}``, a tus ``PATCH``) may be up to
``LOM_MAX_FILE_BYTES``, an import up to ``LOM_MAX_BODY_BYTES``, anything
else (JSON documents, slices, acknowledgements) up to
``LOM_MAX_JSON_BYTES``.  A declared ``Content-Length`` over the limit is
refused before a byte is read; a chunked body is counted as it arrives and
refused once it passes the limit, so no route ever holds more than that in
memory.

A JSON body (``application/json``, ``*+json``) is read here whole (within
its limit) and refused with 422 when its arrays and objects nest deeper than
``LOM_MAX_JSON_DEPTH``, before pydantic, orjson (which stops at 255 levels)
or any recursive walk of the value sees it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

import numpy as np
from fastapi import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.problems import problem
from lom.errors import BadRequest, Issue, LimitExceeded, TooLarge

MAX_HEADER_DIGITS: Final = 18
"""Digits a header integer may have: below 2**63, and far below int()'s own limit."""
_DIGITS: Final = re.compile(rf"[0-9]{{1,{MAX_HEADER_DIGITS}}}")
_STRING: Final = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKETS: Final = bytes(b for b in range(256) if b not in b"[]{}")


def header_int(name: str, value: str | bytes | None) -> int | None:
    """A non-negative integer header (ASCII digits only, as RFC 9110 says); None when absent.

    ``str.isdigit`` also passes "²" and other Unicode digits that ``int`` refuses or reads
    as numbers no client meant; here anything but ``[0-9]{1,18}`` is a 400 naming the
    header."""
    if value is None:
        return None
    text = value.decode("latin-1") if isinstance(value, bytes) else value
    text = text.strip(" \t")
    if not _DIGITS.fullmatch(text):
        raise BadRequest(
            f"{name} must be a whole number of at most {MAX_HEADER_DIGITS} ASCII digits",
            loc=(name,),
        )
    return int(text)


def json_depth(body: bytes) -> int:
    """How deep the arrays and objects of a JSON text nest (brackets inside strings aside)."""
    brackets = _STRING.sub(b"", body).translate(None, _NOT_BRACKETS)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets, dtype=np.uint8)
    # "[" and "{" end in 0xB, "]" and "}" in 0xD
    steps = np.where((codes & 0x0F) == 0x0B, 1, -1).astype(np.int64)
    return int(np.cumsum(steps).max())


def _is_json(scope: Scope) -> bool:
    media = next((v for k, v in scope["headers"] if k == b"content-type"), b"")
    kind = media.split(b";", 1)[0].strip().lower()
    return kind == b"application/json" or kind.endswith(b"+json")


@dataclass(frozen=True, slots=True)
class BodyLimits:
    json_bytes: int
    file_bytes: int
    import_bytes: int


class BodyLimit:
    """ASGI middleware answering 413 for a body over its route's limit, 422 for JSON
    nested deeper than ``max_json_depth``."""

    def __init__(
        self, app: ASGIApp, prefix: str, limits: BodyLimits, *, max_json_depth: int = 64
    ) -> None:
        self.app = app
        self.limits = limits
        self.max_json_depth = max_json_depth
        nodes = re.escape(prefix) + r"/nodes/[^/]+"
        self.files = re.compile(rf"^{nodes}/(?:files/[^/]+|uploads(?:/[^/]+)?)$")
        self.imports = f"{prefix}/import"

    def limit_for(self, method: str, path: str) -> tuple[int, str]:
        if method in ("PUT", "PATCH", "POST") and self.files.match(path):
            return self.limits.file_bytes, "LOM_MAX_FILE_BYTES"
        if path == self.imports:
            return self.limits.import_bytes, "LOM_MAX_BODY_BYTES"
        return self.limits.json_bytes, "LOM_MAX_JSON_BYTES"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        # no route reads a GET's or HEAD's body: those pass untouched (they are most requests)
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD"):
            await self.app(scope, receive, send)
            return
        limit, setting = self.limit_for(scope["method"], scope["path"])
        detail = f"the body may be at most {limit} bytes here ({setting})"
        declared = next((v for k, v in scope["headers"] if k == b"content-length"), None)
        try:
            length = header_int("Content-Length", declared)
        except BadRequest as exc:
            await problem(
                400, exc.message, kind=type(exc), issues=exc.issues, instance=scope["path"]
            )(scope, receive, send)
            return
        if length is not None and length > limit:
            await problem(413, detail, kind=TooLarge, instance=scope["path"])(scope, receive, send)
            return
        if _is_json(scope):
            await self._json(scope, receive, send, limit, detail)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:  # a chunked body that did not say how long it was
                    raise HTTPException(413, detail)
            return message

        await self.app(scope, counted, send)

    async def _json(
        self, scope: Scope, receive: Receive, send: Send, limit: int, detail: str
    ) -> None:
        """Read the JSON body whole, bound its nesting, and hand it on in one message."""
        chunks: list[bytes] = []
        received = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client left
                return
            chunk = message.get("body", b"")
            received += len(chunk)
            if received > limit:
                await problem(413, detail, kind=TooLarge, instance=scope["path"])(
                    scope, receive, send
                )
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        del chunks
        if (depth := json_depth(body)) > self.max_json_depth:
            message_text = (
                f"the JSON nests {depth} levels deep, deeper than {self.max_json_depth} "
                "(LOM_MAX_JSON_DEPTH): send a flatter value"
            )
            await problem(
                422,
                message_text,
                kind=LimitExceeded,
                issues=[Issue((), message_text)],  # the body itself: field ""
                instance=scope["path"],
            )(scope, receive, send)
            return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if sent:
                return await receive()  # the disconnect, when it comes
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)
