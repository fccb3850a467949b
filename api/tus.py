"""``Tus-Resumable`` on every response under an uploads path, errors included.

tus 1.0.0 asks for the header on every response but OPTIONS's; the routes
set it on their own answers, but a refusal (404, 409, 410, 460 ...) is
built by the error handlers, which know nothing of tus.  This middleware
adds it to whatever leaves an uploads URL without it.
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

TUS_VERSION = "1.0.0"


class TusResumableHeader:
    def __init__(self, app: ASGIApp, prefix: str) -> None:
        self.app = app
        self.nodes = f"{prefix}/nodes/"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path: str = scope.get("path", "")
        parts = path[len(self.nodes) :].split("/") if path.startswith(self.nodes) else []
        if scope["type"] != "http" or len(parts) < 2 or parts[1] != "uploads":
            await self.app(scope, receive, send)
            return

        async def with_header(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                if "tus-resumable" not in headers:
                    headers["Tus-Resumable"] = TUS_VERSION
            await send(message)

        await self.app(scope, receive, with_header)
