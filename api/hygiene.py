"""Every response's hygiene: a request id, security headers and one structured access-log line.

Outermost of the middleware, so the fast paths' answers get the same
headers and log lines as the routes'.  The request id is the client's
``X-Request-ID`` when it is a plain token, else a new one; it comes back on
the response and stands in the log line, so a user's report can be matched
to the server's record.  The line keeps only the first characters of a
transfer session's or tus upload's id (:func:`redacted`): the id is what
an anonymous opener proves itself with.  Content-Security-Policy is strict for the API
(JSON needs none of it; ``sandbox`` for the files), the viewer's own for ``/viewer``,
and the docs pages' own, which lets them load from this server alone.
"""

from __future__ import annotations

import logging
import re
import secrets
import time
from typing import Final

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.logs import ACCESS_LOGGER

log = logging.getLogger(ACCESS_LOGGER)
REQUEST_ID: Final = re.compile(rb"^[A-Za-z0-9._:-]{1,64}$")
SECURITY_HEADERS: Final = (
    ("X-Content-Type-Options", "nosniff"),
    ("X-Frame-Options", "DENY"),
    ("Referrer-Policy", "no-referrer"),
)
STATIC: Final = tuple((k.lower().encode(), v.encode()) for k, v in SECURITY_HEADERS)
API_POLICY: Final = "default-src 'none'; frame-ancestors 'none'; sandbox"
"""JSON needs none of it; a node file that a browser would render (served as an attachment,
api.downloads) would run in an opaque origin, without scripts, were it shown after all."""
VIEWER_POLICY: Final = (
    "default-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
    "style-src 'self'; script-src 'self'; object-src 'none'; base-uri 'none'; "
    "form-action 'self'; frame-ancestors 'none'"
)
DOC_PAGES: Final = ("/docs", "/redoc")
DOCS_POLICY: Final = (
    "default-src 'self'; img-src 'self' data:; connect-src 'self'; "
    "style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'; "
    "worker-src 'self' blob:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)
"""Swagger UI and ReDoc from this server only (api.docs_pages): Swagger UI starts from an
inline script, both style inline, ReDoc searches in a blob worker; nothing from elsewhere,
not even the logo ReDoc would fetch from its CDN."""
POLICY_BYTES: Final = {p: p.encode() for p in (API_POLICY, VIEWER_POLICY, DOCS_POLICY)}
KEPT_ID_CHARS: Final = 8
"""Of a session's, upload's or agent job's id, what the access log keeps: enough to match
lines up.  An anonymous caller's id is its only key, so the rest is not written down."""
_OPENED_ID: Final = re.compile(
    rf"((?:/nodes/[^/]+/(?:files/[^/]+/sessions|uploads)|/agents)/[^/]{{{KEPT_ID_CHARS}}})[^/]+"
)


def redacted(path: str) -> str:
    """``path`` as the access log keeps it: an opened thing's id cut short, with "…"."""
    return _OPENED_ID.sub(r"\1…", path, count=1)


def policy_for(path: str) -> str:
    if path.startswith("/viewer"):
        return VIEWER_POLICY
    if path.startswith(DOC_PAGES):
        return DOCS_POLICY
    return API_POLICY


def headers_for(path: str, request_id: str | None) -> dict[str, str]:
    """The headers :class:`Hygiene` adds, for a response sent around it (an unhandled error's)."""
    found = dict(SECURITY_HEADERS)
    if request_id:
        found["X-Request-ID"] = request_id
    found["Content-Security-Policy"] = policy_for(path)
    return found


class Hygiene:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        given = next((v for k, v in scope["headers"] if k == b"x-request-id"), None)
        request_id = given.decode() if given and REQUEST_ID.match(given) else secrets.token_hex(8)
        scope.setdefault("state", {})["request_id"] = request_id  # request.state.request_id
        path: str = scope["path"]
        policy = policy_for(path)
        status = 500  # what the log says if the app never starts a response

        extra = [
            (b"x-request-id", request_id.encode()),
            *STATIC,
            (b"content-security-policy", POLICY_BYTES[policy]),
        ]

        async def stamped(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                # raw pairs appended, not MutableHeaders: this runs on every answer
                message["headers"] = [*message.get("headers", ()), *extra]
            await send(message)

        try:
            await self.app(scope, receive, stamped)
        finally:
            if log.isEnabledFor(logging.INFO):
                client = scope.get("client")
                fields = {
                    "request_id": request_id,
                    "method": scope["method"],
                    "path": redacted(path),
                    "query": scope.get("query_string", b"").decode("latin-1") or None,
                    "status": status,
                    "ms": round((time.perf_counter() - started) * 1e3, 2),
                    "client": client[0] if client else None,
                }
                # api.logs renders the fields as JSON or text (LOM_LOG_FORMAT)
                log.info(
                    "%s %s %s",
                    fields["method"],
                    fields["path"],
                    status,
                    extra={"request_id": request_id, "access": fields},
                )
