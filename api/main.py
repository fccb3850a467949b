"""The application: routers, error handlers and the database opened in the lifespan."""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from starlette.middleware.cors import CORSMiddleware

from api import errors, viewer_app
from api.auth import Authenticate, document_anonymous_reads
from api.fast_paths import FastPaths
from api.hygiene import Hygiene
from api.limits import BodyLimit, BodyLimits
from api.mqtt import Bridge
from api.problems import ERRORS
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
from storage.hub import Hub
from storage.route_graph import RouteGraph
from storage.tokens import TokenBook

API_PREFIX = "/api/v1"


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
        app.state.database = database or Database.open(config)
        app.state.documents = DocumentReader.for_database(
            app.state.database, pool_size=config.db_read_pool_size
        )
        app.state.blobs = BlobStore.from_settings(config)
        app.state.file_reads = FileReads.for_database(app.state.database, app.state.blobs)
        app.state.acks = Acks.for_database(app.state.database)
        app.state.hub = Hub(
            app.state.database, poll_s=config.event_poll_s, retention_s=config.event_retention_s
        )
        await app.state.hub.start()
        app.state.tokens = TokenBook(app.state.database, cache_s=config.token_cache_s)
        app.state.hub.listen(
            lambda entry: entry.topic == events.TOKENS,
            lambda entry: app.state.tokens.forget(str(entry.data.get("token_id"))),
        )
        app.state.site_store = robots.loop_store(app.state.database, app.state.blobs)
        app.state.runs = Runs(app.state.database, config, app.state.hub)
        await app.state.runs.start()
        app.state.bridge = None
        if config.mqtt_url:  # optional: a broker away at start-up is tried again, not fatal
            app.state.bridge = Bridge(
                config.mqtt_url,
                config.mqtt_prefix,
                database=app.state.database,
                hub=app.state.hub,
                tokens=app.state.tokens,
                leases=app.state.runs.leases,
            )
            await app.state.bridge.start()
        app.state.route_graph = RouteGraph(
            app.state.database, config.route_landmarks, preload=config.route_preload
        )
        app.state.experiment_runs = ExperimentRuns()
        app.state.agent_jobs = AgentJobs(app.state.database, max_budget=config.agent_max_budget)
        # what start-up built lives as long as the process: keep it out of the
        # collector's full passes, which otherwise scan it all (tail latency)
        gc.freeze()
        try:
            yield
        finally:
            if app.state.bridge is not None:
                await app.state.bridge.aclose()
            await app.state.runs.aclose()
            await app.state.hub.aclose()
            app.state.route_graph.close()
            app.state.agent_jobs.close()
            app.state.acks.close()
            if app.state.site_store is not None:
                app.state.site_store.close()
            app.state.file_reads.close()
            await app.state.documents.aclose()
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
    app.add_middleware(Hygiene)  # outermost: every answer gets its headers and log line
    errors.register(app)
    return app
