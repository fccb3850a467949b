"""The one uvicorn configuration `lom serve` runs (and the end-to-end tests start).

uvicorn bounds little by itself: its httptools protocol takes header lines of
any length and any number of them, waits for ever for a request head that
arrives a byte at a time, and keeps every idle socket it accepted.
:class:`GuardedProtocol` adds what it lacks:

* a **header timeout**: a connection that has not sent a complete request
  head ``LOM_HEADER_TIMEOUT_S`` after it opened (or after its last answer) is
  closed, with a 408 when part of a head came;
* **head bounds**: a request line and headers over ``LOM_MAX_HEADER_BYTES``,
  or more than ``LOM_MAX_HEADERS`` fields, get 431 and the connection closed,
  before the parser buffers more;
* **a connection cap**: past ``LOM_MAX_CONNECTIONS`` open connections a new
  one closes the idlest connections that have no request running (oldest
  activity first), or itself when every one is busy, so idle sockets cannot
  starve new clients;
* **a request cap**: past ``LOM_MAX_CONCURRENCY`` requests in hand, a new
  one gets uvicorn's 503 (uvicorn's own limit would count idle connections).

Proxy headers (``X-Forwarded-For``, ``-Proto``) are believed only from the
addresses in ``LOM_FORWARDED_ALLOW_IPS`` (none by default): the client's
address, which rate limits, quotas and the access log use, is the socket's.
Behind a reverse proxy (nginx, Caddy, a load balancer), list the proxy's
address there, have it set ``X-Forwarded-For`` itself (replacing what the
client sent), and leave the proxy's own header and idle timeouts at or below
these.
"""

from __future__ import annotations

import asyncio
import heapq
import logging
import resource
import time
from dataclasses import dataclass
from typing import Any

import uvicorn
from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol
from uvicorn.server import ServerState

from storage.config import Settings

log = logging.getLogger("uvicorn.error")
FD_RESERVE = 256
"""File descriptors kept for the database, blobs and logs when capping connections."""


@dataclass(frozen=True, slots=True)
class EdgeLimits:
    header_timeout_s: float = 10.0
    max_header_bytes: int = 64 * 1024
    max_headers: int = 100
    max_connections: int = 4096
    max_concurrency: int = 2048


class EdgeConfig(uvicorn.Config):
    """uvicorn's Config with the limits :class:`GuardedProtocol` reads (picklable, for
    ``workers > 1``)."""

    edge: EdgeLimits = EdgeLimits()


class _Refused(Exception):
    """Raised inside a parser callback to stop parsing a head over its bounds."""


def _idle(protocol: object) -> bool:
    """A connection with no request running: waiting for (or reading) a head."""
    if not isinstance(protocol, GuardedProtocol) or protocol.transport.is_closing():
        return False
    cycle = protocol.cycle
    return (cycle is None or cycle.response_complete) and not protocol.pipeline


class GuardedProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a header timeout, head bounds and a connection cap."""

    def __init__(
        self,
        config: uvicorn.Config,
        server_state: ServerState,
        app_state: dict[str, Any],
        _loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(config, server_state, app_state, _loop)
        self.edge: EdgeLimits = getattr(config, "edge", EdgeLimits())
        self.last_active = time.monotonic()
        self._in_head = True
        self._head_bytes = 0
        self._header_count = 0
        self._head_timer: asyncio.TimerHandle | None = None
        self._refusal: tuple[int, str] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        super().connection_made(transport)  # type: ignore[arg-type]
        self._arm()
        self._make_room()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        self.last_active = time.monotonic()
        if not self._in_head:
            super().data_received(data)
            return
        allowed = self.edge.max_header_bytes - self._head_bytes
        self._head_bytes += len(data)
        if len(data) <= allowed:
            super().data_received(data)
            return
        # feed what the head may still take; the rest only if the head ended within it
        super().data_received(data[:allowed])
        if self._in_head and not self.transport.is_closing():
            self._refuse(431, "the request head is too large")
        elif not self.transport.is_closing():
            super().data_received(data[allowed:])

    def on_message_begin(self) -> None:
        self._header_count = 0
        super().on_message_begin()

    def on_header(self, name: bytes, value: bytes) -> None:
        self._header_count += 1
        if self._header_count > self.edge.max_headers:
            self._refusal = (431, "too many header fields")
            raise _Refused
        super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self._in_head = False
        self._disarm()
        # uvicorn's own limit counts open connections too, which the cap bounds already:
        # here only requests in hand count (past the limit uvicorn answers 503)
        busy = len(self.tasks) >= self.edge.max_concurrency
        self.limit_concurrency = 0 if busy else None
        super().on_headers_complete()

    def on_message_complete(self) -> None:
        self._in_head = True
        self._head_bytes = 0
        super().on_message_complete()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self.last_active = time.monotonic()
        if not self.transport.is_closing():
            self._arm()

    def send_400_response(self, msg: str) -> None:
        if self._refusal is not None:  # a bound of ours stopped the parser
            status, reason = self._refusal
            self._refusal = None
            self._refuse(status, reason)
            return
        super().send_400_response(msg)

    def _refuse(self, status: int, reason: str) -> None:
        self._disarm()
        body = reason.encode("ascii")
        self.transport.write(
            b"".join(
                (
                    STATUS_LINE[status],
                    b"content-type: text/plain; charset=utf-8\r\n",
                    b"content-length: %d\r\nconnection: close\r\n\r\n" % len(body),
                    body,
                )
            )
        )
        self.transport.close()

    def _arm(self) -> None:
        self._disarm()
        self._head_timer = self.loop.call_later(self.edge.header_timeout_s, self._head_timeout)

    def _disarm(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timeout(self) -> None:
        self._head_timer = None
        if self.transport.is_closing() or not self._in_head:
            return
        if self._head_bytes:
            self._refuse(408, "the request head did not arrive in time")
        else:
            self.transport.close()

    def _make_room(self) -> None:
        """Past the cap, close the idlest connections without a running request."""
        open_now = [c for c in self.connections if not c.transport.is_closing()]
        excess = len(open_now) - self.edge.max_connections
        if excess <= 0:
            return
        candidates = (c for c in open_now if c is not self and _idle(c))
        idlest = heapq.nsmallest(excess, candidates, key=lambda c: c.last_active)  # type: ignore[union-attr]
        for protocol in idlest:
            protocol.transport.close()
        if len(idlest) < excess:  # every other connection is busy: this one goes
            self.transport.close()


def raise_fd_limit() -> int:
    """Raise the soft limit of open files to the hard one; the soft limit now in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or soft < hard:
        target = hard if hard != resource.RLIM_INFINITY else max(soft, 1 << 20)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError):
            log.warning("could not raise the open-file limit from %d", soft)
    return soft


def build(
    settings: Settings,
    *,
    host: str | None = None,
    port: int | None = None,
    workers: int = 1,
    log_config: dict[str, Any] | None = None,
) -> EdgeConfig:
    """The uvicorn configuration of the API server under ``settings``."""
    files = raise_fd_limit()
    connections = max(16, min(settings.max_connections, files - FD_RESERVE))
    trusted = ",".join(settings.forwarded_allow_ips)
    config = EdgeConfig(
        "api.main:create_app",
        factory=True,
        host=host or settings.host,
        port=port or settings.port,
        workers=workers,
        http=GuardedProtocol,
        log_level=settings.log_level,
        log_config=log_config,
        access_log=False,  # api/hygiene.py writes one JSON line a request instead
        proxy_headers=bool(trusted),
        forwarded_allow_ips=trusted,
        h11_max_incomplete_event_size=settings.max_header_bytes,
        timeout_keep_alive=settings.keep_alive_s,
        backlog=settings.backlog,
    )
    config.edge = EdgeLimits(
        header_timeout_s=settings.header_timeout_s,
        max_header_bytes=settings.max_header_bytes,
        max_headers=settings.max_headers,
        max_connections=connections,
        max_concurrency=settings.max_concurrency,
    )
    return config


def run(config: EdgeConfig) -> None:
    """Serve ``config`` as ``uvicorn.run`` would, in one process or ``config.workers``."""
    from uvicorn.supervisors import Multiprocess

    if config.workers > 1:
        Multiprocess(config, sockets=[config.bind_socket()]).run()
        return
    server = uvicorn.Server(config)
    server.run()
    if not server.started:
        raise SystemExit(3)
