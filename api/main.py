"""The application: routers, error handlers and the database opened in the lifespan."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Any

from anyio import to_thread
from fastapi import FastAPI
from sqlalchemy import literal, select
from sqlalchemy.exc import OperationalError
from starlette.middleware.cors import CORSMiddleware
from starlette.types import ASGIApp, Receive, Scope, Send

from api import docs_pages, errors, openapi, viewer_app
from api.auth import Authenticate, document_anonymous_reads
from api.fast_paths import FastPaths
from api.hygiene import Hygiene
from api.limits import BodyLimit, BodyLimits
from api.prefix import API_PREFIX
from api.problems import ERRORS, problem
from api.rate import RateLimiter
from api.routes import (
    agents,
    bundle,
    catalogue,
    device_types,
    experiments,
    features,
    files,
    lom,
    meshes,
    nodes,
    routing,
    series,
    sims,
    tokens,
    transfers,
    uploads,
    values,
    variables,
)
from api.routes import events as event_routes
from api.services import Services
from api.services import build as build_services
from api.tus import TusResumableHeader
from lom.errors import Unavailable
from storage.config import Settings, get_settings
from storage.db import Database

log = logging.getLogger(__name__)


def create_app(
    settings: Settings | None = None,
    database: Database | None = None,
    *,
    services: Services | None = None,
    fast_paths: bool = True,
) -> FastAPI:
    """Build the app over the services :func:`api.services.build` makes.

    The lifespan builds them over ``database``, or over one it opens and
    disposes of; ``services`` hands in ones already built (a test's, over
    its transaction), which the app uses from the start and never stops.
    ``fast_paths=False`` leaves the hot reads (documents, file downloads,
    transfer slices) to their FastAPI routes: the same answers, several
    times the overhead; tests compare the two.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if services is not None:
            yield
            return
        # threads take the GIL in turns this long: the event loop waits less behind a route
        # search, a mesh or a simulation frame on a worker thread (bench/abuse.py)
        sys.setswitchinterval(config.switch_interval_ms / 1000)
        built = build_services(config, database or Database.open(config))
        app.state.services = built  # API requests answer 503 until it is ready
        connecting = None
        if await to_thread.run_sync(_answers, built.database):
            await built.start()
        else:  # started without its database: serve 503s, and connect when it comes back
            log.warning("the database is not reachable: serving 503 until it answers")
            connecting = asyncio.create_task(
                _when_reachable(built.database, config.database_retry_max_s, built.start)
            )
        try:
            yield
        finally:
            if connecting is not None:
                connecting.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await connecting
            await built.aclose()
            if database is None:
                built.database.dispose()

    config = services.settings if services is not None else settings or get_settings()
    enabled = config.telemetry
    app = FastAPI(
        telemetry={"tracing": enabled, "metrics": enabled, "logs": enabled},
        title="LOM server",
        version="0.1.0",
        summary="Local Object Models of the nodes of a control network",
        lifespan=lifespan,
        generate_unique_id_function=openapi.operation_id,
        docs_url=None,  # api.docs_pages serves them, with their assets from this server
        redoc_url=None,
    )
    app.state.settings = config
    if services is not None:
        app.state.services = services
    # the routes viewers poll come first: matching is a scan in this order
    for module in (
        lom,
        nodes,
        variables,
        values,
        series,
        files,
        transfers,
        uploads,
        meshes,
        sims,
        event_routes,
        routing,
        agents,
        experiments,
        features,
        device_types,
        bundle,
        catalogue,
        tokens,
    ):
        app.include_router(module.router, prefix=API_PREFIX, responses=ERRORS)
    docs_pages.add(app)
    app.add_route(viewer_app.PREFIX, viewer_app.to_viewer, include_in_schema=False)
    app.mount(viewer_app.PREFIX, viewer_app.viewer(config.viewer_dir), name="viewer")
    app.add_middleware(TusResumableHeader, prefix=API_PREFIX)
    if fast_paths:
        app.add_middleware(FastPaths, prefix=API_PREFIX)
    app.add_middleware(
        BodyLimit,
        prefix=API_PREFIX,
        limits=BodyLimits(
            json_bytes=config.max_json_bytes,
            file_bytes=config.max_file_bytes,
            import_bytes=config.max_body_bytes,
        ),
        max_json_depth=config.max_json_depth,
    )
    app.add_middleware(
        Authenticate,
        prefix=API_PREFIX,
        reads_need_token=config.reads_need_token,
        limiter=RateLimiter(config.rate_per_s, config.rate_burst) if config.rate_per_s else None,
    )
    if config.cors_origins:  # off by default: the viewer is served from the same origin
        app.add_middleware(
            CORSMiddleware,
            allow_origins=config.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
            expose_headers=["ETag", "Location", "X-Request-ID", "Upload-Offset", "Tus-Resumable"],
        )
    if not config.reads_need_token:
        document_anonymous_reads(app)
    openapi.serve_whole(app)
    app.add_middleware(NotReady, prefix=API_PREFIX, retry_after_s=1)
    app.add_middleware(Hygiene)  # outermost: every answer gets its headers and log line
    errors.register(app)
    return app


def _answers(database: Database) -> bool:
    """Whether the database answers a trivial query now."""
    try:
        with database.read() as session:
            session.execute(select(literal(1)))
    except (OperationalError, OSError) as exc:
        log.info("the database does not answer: %s", exc)
        return False
    return True


async def _when_reachable(
    database: Database, longest_s: float, then: Callable[[], Awaitable[None]]
) -> None:
    """Wait for the database, the pauses doubling up to ``longest_s``, then run ``then``; a
    start that fails (the database went again) is tried again the same way."""
    pause = min(0.1, longest_s)
    while True:
        if await to_thread.run_sync(_answers, database):
            try:
                await then()
                log.info("the database answers: serving")
                return
            except (OperationalError, OSError, Unavailable) as exc:
                log.warning("start-up failed, trying again: %s", exc)
        await asyncio.sleep(pause)
        pause = min(pause * 2, longest_s)


def _ready(app: Any) -> bool:
    services: Services | None = getattr(app.state, "services", None)
    return services is not None and services.ready


class NotReady:
    """Every API request gets 503 and Retry-After until the app's services have started (the
    database was away at start-up); a websocket is closed with 1013, try again later."""

    def __init__(self, app: ASGIApp, *, prefix: str, retry_after_s: int) -> None:
        self.app = app
        self.prefix = prefix
        self.retry_after = str(retry_after_s)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] in ("http", "websocket")
            and not _ready(scope["app"])
            and scope["path"].startswith(self.prefix)
        ):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1013})
                return
            response = problem(
                503,
                "the server is waiting for its database; retry",
                kind=Unavailable,
                instance=scope["path"],
                headers={"Retry-After": self.retry_after},
            )
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)
