"""How much a request may send: a body limit for every route, by what the route takes.

A file (``PUT .../files/{index}``, a tus ``PATCH``) may be up to
``LOM_MAX_FILE_BYTES``, an import up to ``LOM_MAX_BODY_BYTES``, anything
else (JSON documents, slices, acknowledgements) up to
``LOM_MAX_JSON_BYTES``.  A declared ``Content-Length`` over the limit is
refused before a byte is read; a chunked body is counted as it arrives and
refused once it passes the limit, so no route ever holds more than that in
memory.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from fastapi import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.problems import problem


@dataclass(frozen=True, slots=True)
class BodyLimits:
    json_bytes: int
    file_bytes: int
    import_bytes: int


class BodyLimit:
    """ASGI middleware answering 413 for a body over its route's limit."""

    def __init__(self, app: ASGIApp, prefix: str, limits: BodyLimits) -> None:
        self.app = app
        self.limits = limits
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
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await problem(413, "Content too large", detail, instance=scope["path"])(
                scope, receive, send
            )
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
