"""Read-only catalogues: standard network-variable types, perf:// resolution, health."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from sqlalchemy import text

from api.auth import READ
from api.deps import DatabaseDep, SessionDep
from lom import snvt
from lom.device_types import ArtefactPublic
from lom.errors import NotFound
from storage import migrate, registry

router = APIRouter()


@router.get("/snvt", tags=["catalogue"], dependencies=[READ])
def list_standard_types() -> list[dict[str, Any]]:
    """The standard network-variable types this server checks values against."""
    return [t.describe() for t in sorted(snvt.CATALOGUE.values(), key=lambda t: t.number)]


@router.get("/snvt/{name}", tags=["catalogue"], dependencies=[READ])
def get_standard_type(name: str) -> dict[str, Any]:
    """One standard type: number, size on the wire, fields, units and ranges."""
    found = snvt.lookup(name)
    if found is None:
        raise NotFound(f"no standard type {name!r}", loc=("name",))
    return found.describe()


@router.get("/resolve", tags=["device types"], dependencies=[READ])
def resolve(
    session: SessionDep,
    ref: Annotated[str, Query(max_length=300, examples=["perf://elma-leg/leg-afsm@1.0.0"])],
) -> ArtefactPublic:
    """Resolve a virtual performance-model reference to its artefact and where to fetch it."""
    return registry.resolve(session, ref)


@router.get("/health", tags=["health"], dependencies=[READ])
def health(database: DatabaseDep, request: Request) -> dict[str, Any]:
    """Liveness, the database's schema revision, and the MQTT bridge's connection (null: off)."""
    with database.read() as session:
        session.execute(text("SELECT 1"))
    bridge = getattr(request.app.state, "bridge", None)
    return {
        "status": "ok",
        "database": database.engine.dialect.name,
        "schema_revision": migrate.current(database.engine),
        "mqtt": None if bridge is None else bridge.status(),
    }
