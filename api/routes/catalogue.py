"""Read-only catalogues: standard network-variable types, problem types, perf:// resolution,
health."""

from __future__ import annotations

import inspect
from typing import Annotated, Any

from fastapi import Path, Query, Request, Response

from api.auth import READ
from api.deps import Cursor, DatabaseDep, PageSize, SessionDep, services_of
from api.errors import status_of
from api.problems import problem_type
from api.responses import page
from api.routes import resource_router
from lom import errors, snvt
from lom.device_types import ArtefactPublic
from lom.errors import NotFound
from lom.types import Model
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


class ProblemType(Model):
    """What a problem ``type`` of ours means (RFC 9457 section 3.1.1)."""

    type: str
    title: str
    status: int
    description: str


def _problem_type(kind: type[errors.LomError]) -> ProblemType:
    about = inspect.getdoc(kind) or kind.title
    return ProblemType(
        type=problem_type(kind), title=kind.title, status=status_of(kind), description=about
    )


@router.get("/problems", tags=["catalogue"], dependencies=[READ])
def list_problem_types() -> dict[str, list[ProblemType]]:
    """Every problem type this server answers with besides ``about:blank``."""
    return {"items": [_problem_type(kind) for kind in errors.kinds().values()]}


@router.get("/problems/{slug}", tags=["catalogue"], dependencies=[READ])
def get_problem_type(slug: Annotated[str, Path(max_length=64)]) -> ProblemType:
    """What the problem type ``…/problems/{slug}`` means: the page its ``type`` URI names."""
    kind = errors.kinds().get(slug)
    if kind is None:
        raise NotFound(f"no problem type {slug!r}", loc=("slug",), part="path")
    return _problem_type(kind)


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
    what this process has not written as it came (``losses``), what its background
    work has done (``background``: documents rendered again after their values moved,
    SQLite checkpoints and the pages they copied; null where it does not run), and on
    SQLite how busy its one writer is (``sqlite_writer``: turns taken, the seconds they
    held it in all and the longest, the turns that waited, the longest wait, the writers
    that gave up).

    ``losses`` are this process's counters since it started (``losses.process`` names it):
    behind a load balancer, each process answers for its own, so ask each of them.
    """
    with database.read() as session:
        revision = migrate.applied(session)  # the database answers: it is alive
    services = services_of(request.app)
    bridge, runs = services.bridge, services.runs
    gate = database.gate
    losses: dict[str, Any] = {
        "process": None if runs is None else runs.leadership.identity,
        **(FrameCounts() if runs is None else runs.driver.frame_counts).public(),
        "mqtt_outbox_dropped": None if bridge is None else bridge.dropped,
        "mqtt_sets_rejected": None if bridge is None else bridge.rejected,
        "sqlite_write_timeouts": None if gate is None else gate.timeouts,
    }
    refresher, checkpointer = services.refresher, services.checkpointer
    background: dict[str, Any] = {
        "documents_rendered": None if refresher is None else refresher.rendered,
        "sqlite_checkpoints": None if checkpointer is None else checkpointer.passes,
        "sqlite_pages_checkpointed": None if checkpointer is None else checkpointer.pages,
    }
    return {
        "status": "ok",
        "database": database.engine.dialect.name,
        "schema_revision": revision,
        "mqtt": None if bridge is None else bridge.status(),
        "losses": losses,
        "background": background,
        "sqlite_writer": None if gate is None else gate.counts(),
    }
