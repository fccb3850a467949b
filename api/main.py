"""The application: routers, error handlers and the database opened in the lifespan."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager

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
from api.mqtt import Bridge
from api.prefix import API_PREFIX
from api.problems import ERRORS, problem
from api.rate import RateLimiter
from api.routes import (
    agents,
    catalogue,
    device_types,
    experiments,
    features,
    files,
    lom,
    meshes,
    nodes,
    routing,
    sims,
    tokens,
    transfer,
    transfers,
    uploads,
    variables,
)
from api.routes import events as event_routes
from api.tus import TusResumableHeader
from lom.errors import Unavailable
from models3d import loader
from sim_bridge.experiment_runs import ExperimentRuns
from sim_bridge.runner import Runs
from storage import events, robots
from storage.acks import Acks
from storage.agents import AgentJobs
from storage.blobs import BlobStore
from storage.config import Settings, get_settings
from storage.db import Database
from storage.documents import DocumentReader
from storage.file_reads import FileReads
from storage.housekeeping import Housekeeper
from storage.hub import Hub
from storage.processes import BudgetedWorker
from storage.route_graph import RouteGraph
from storage.tokens import TokenBook

log = logging.getLogger(__name__)


def create_app(
    settings: Settings | None = None, database: Database | None = None, *, fast_paths: bool = True
) -> FastAPI:
    """Build the app; ``database`` lets a caller (a test) hand in one it owns.

    ``fast_paths=False`` leaves the hot reads (documents, file downloads,
    transfer slices) to their FastAPI routes: the same answers, several
    times the overhead; tests compare the two.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        owned = database is None
        # threads take the GIL in turns this long: the event loop waits less behind a route
        # search, a mesh or a simulation frame on a worker thread (bench/abuse.py)
        sys.setswitchinterval(config.switch_interval_ms / 1000)
        app.state.ready = False  # API requests answer 503 until the services have started
        app.state.database = database or Database.open(config)
        app.state.documents = DocumentReader.for_database(
            app.state.database, pool_size=config.db_read_pool_size
        )
        app.state.blobs = BlobStore.from_settings(config)
        app.state.file_reads = FileReads.for_database(app.state.database, app.state.blobs)
        app.state.acks = Acks.for_database(app.state.database)
        app.state.hub = Hub(app.state.database, poll_s=config.event_poll_s)
        app.state.tokens = TokenBook(app.state.database, cache_s=config.token_cache_s)
        app.state.site_store = robots.loop_store(app.state.database, app.state.blobs)
        app.state.runs = Runs(app.state.database, config, app.state.hub)
        app.state.bridge = None
        app.state.route_graph = None
        app.state.experiment_runs = ExperimentRuns(BudgetedWorker("experiments"))
        app.state.agent_jobs = AgentJobs(
            app.state.database,
            max_budget=config.agent_max_budget,
            settings=config,
            processes=config.expensive_threads,
        )
        app.state.housekeeper = Housekeeper(app.state.database, app.state.blobs, config)
        started: list[str] = []

        async def start_services() -> None:
            """What needs the database to start, once it answers; then the API serves.  Tried
            again from the first step not done if the database goes meanwhile."""
            if "hub" not in started:
                await app.state.hub.start()
                app.state.hub.listen(
                    lambda entry: entry.topic == events.TOKENS,
                    lambda entry: app.state.tokens.forget(str(entry.data.get("token_id"))),
                )
                started.append("hub")
            if "runs" not in started:
                await app.state.runs.start()  # its hub listeners are taken once however often
                started.append("runs")
            # optional: a broker away at start-up is tried again, not fatal
            if config.mqtt_url and app.state.bridge is None:
                app.state.bridge = Bridge(
                    config.mqtt_url,
                    config.mqtt_prefix,
                    database=app.state.database,
                    hub=app.state.hub,
                    tokens=app.state.tokens,
                    leases=app.state.runs.leases,
                    settings=config,
                )
                await app.state.bridge.start()
            if app.state.route_graph is None:
                app.state.route_graph = RouteGraph(
                    app.state.database, config.route_landmarks, preload=config.route_preload
                )
            await app.state.housekeeper.start()
            app.state.ready = True
            # what start-up built lives as long as the process: keep it out of the
            # collector's full passes, which otherwise scan it all (tail latency)
            gc.freeze()

        connecting = None
        if await to_thread.run_sync(_answers, app.state.database):
            await start_services()
        else:  # started without its database: serve 503s, and connect when it comes back
            log.warning("the database is not reachable: serving 503 until it answers")
            connecting = asyncio.create_task(
                _when_reachable(app.state.database, config.database_retry_max_s, start_services)
            )
        try:
            yield
        finally:
            if connecting is not None:
                connecting.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await connecting
            await app.state.housekeeper.aclose()
            if app.state.bridge is not None:
                await app.state.bridge.aclose()
            if "runs" in started:
                await app.state.runs.aclose()
            await app.state.hub.aclose()
            if app.state.route_graph is not None:
                app.state.route_graph.close()
            app.state.agent_jobs.close()
            app.state.experiment_runs.close()
            app.state.acks.close()
            if app.state.site_store is not None:
                app.state.site_store.close()
            app.state.file_reads.close()
            await app.state.documents.aclose()
            loader.shutdown()  # the mesh loaders' processes
            if owned:
                app.state.database.dispose()

    config = settings or get_settings()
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
    # the routes viewers poll come first: matching is a scan in this order
    for module in (
        lom,
        nodes,
        variables,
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
        transfer,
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
            and not getattr(scope["app"].state, "ready", True)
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
