"""Read-only catalogues: standard network-variable types, perf:// resolution, health."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Query, Request, Response

from api.auth import READ
from api.deps import Cursor, DatabaseDep, PageSize, SessionDep
from api.responses import page
from api.routes import resource_router
from lom import snvt
from lom.device_types import ArtefactPublic
from lom.errors import NotFound
from sim_bridge.frames import FrameCounts
from storage import migrate, registry

router = resource_router()


@router.get("/snvt", tags=["catalogue"], response_model=snvt.StandardTypePage, dependencies=[READ])
def list_standard_types(request: Request, limit: PageSize, cursor: Cursor = None) -> Response:
    """The standard network-variable types this server checks values against, by number."""
    return page(request, snvt.page(limit=limit, cursor=cursor))


@router.get("/snvt/{name}", tags=["catalogue"], dependencies=[READ])
def get_standard_type(name: str) -> dict[str, Any]:
    """One standard type: number, size on the wire, fields, units and ranges."""
    found = snvt.lookup(name)
    if found is None:
        raise NotFound(f"no standard type {name!r}", loc=("name",))
    return found.describe()


@router.get("/resolve", tags=["device types"], dependencies=[READ])
def resolve_reference(
    session: SessionDep,
    ref: Annotated[str, Query(max_length=300, examples=["perf://elma-leg/leg-afsm@1.0.0"])],
) -> ArtefactPublic:
    """Resolve a virtual performance-model reference to its artefact and where to fetch it."""
    return registry.resolve(session, ref)


@router.get("/health", tags=["health"], dependencies=[READ])
def get_health(database: DatabaseDep, request: Request) -> dict[str, Any]:
    """Liveness, the database's schema revision, the MQTT bridge's connection (null: off),
    and what this process has not written as it came (``losses``).

    ``losses`` are this process's counters since it started (``losses.process`` names it):
    behind a load balancer, each process answers for its own, so ask each of them.
    """
    with database.read() as session:
        revision = migrate.applied(session)  # the database answers: it is alive
    state = request.app.state
    bridge = getattr(state, "bridge", None)
    runs = getattr(state, "runs", None)
    gate = database.gate
    losses: dict[str, Any] = {
        "process": None if runs is None else runs.identity,
        **(FrameCounts() if runs is None else runs.frame_counts).public(),
        "mqtt_outbox_dropped": None if bridge is None else bridge.dropped,
        "mqtt_sets_rejected": None if bridge is None else bridge.rejected,
        "sqlite_write_timeouts": None if gate is None else gate.timeouts,
    }
    return {
        "status": "ok",
        "database": database.engine.dialect.name,
        "schema_revision": revision,
        "mqtt": None if bridge is None else bridge.status(),
        "losses": losses,
    }
