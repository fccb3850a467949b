"""The application: routers, error handlers and the database opened in the lifespan."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI

from api import errors
from api.routes import catalogue, device_types, features, lom, nodes, transfer, variables
from storage.config import Settings, get_settings
from storage.db import Database, make_engine

API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    """Build the app; ``database`` lets a caller (a test) hand in one it owns."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        owned = database is None
        app.state.database = database or Database(make_engine(settings or get_settings()))
        try:
            yield
        finally:
            if owned:
                app.state.database.dispose()

    app = FastAPI(
        title="LOM server",
        version="0.1.0",
        summary="Local Object Models of the nodes of a control network",
        lifespan=lifespan,
    )
    api = APIRouter(prefix=API_PREFIX)
    for module in (nodes, lom, variables, features, device_types, transfer, catalogue):
        api.include_router(module.router)
    app.include_router(api)
    errors.register(app)
    return app
