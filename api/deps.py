"""Dependencies, as named aliases over the app's :class:`api.services.Services`."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

from fastapi import Depends, Header, Query, Request
from sqlalchemy.orm import Session

from lom.errors import Invalid, Unavailable
from lom.types import NO_NUL
from sim_bridge.experiment_runs import ExperimentRuns
from sim_bridge.runner import Runs
from storage.config import Settings
from storage.db import Database
from storage.files.blobs import BlobStore
from storage.runtime.agents import AgentJobs
from storage.runtime.hub import Hub
from storage.runtime.loop.acks import AckWriter
from storage.runtime.loop.documents import DocumentSource
from storage.runtime.loop.file_reads import FileSource
from storage.runtime.route_graph import RouteGraph

if TYPE_CHECKING:  # api.services imports what imports this module
    from api.services import Services

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


# Dependencies that never block are ``async def``: a plain ``def`` costs a
# hand-off to a worker thread on every request.


def services_of(app: Any) -> Services:
    """The services the app was built over (:mod:`api.services`)."""
    services: Services = app.state.services
    return services


T = TypeVar("T")


def _service(pick: Callable[[Services], T]) -> Any:
    """A dependency on one of the services."""

    async def service(request: Request) -> T:
        return pick(services_of(request.app))

    return Depends(service)


def _route_graph(services: Services) -> RouteGraph:
    if services.route_graph is None:  # only before start-up, when requests are refused
        raise Unavailable("the route graph is not loaded yet; retry")
    return services.route_graph


DatabaseDep = Annotated[Database, _service(lambda s: s.database)]
ExperimentRunsDep = Annotated[ExperimentRuns, _service(lambda s: s.experiment_runs)]
AgentJobsDep = Annotated[AgentJobs, _service(lambda s: s.agent_jobs)]
RouteGraphDep = Annotated[RouteGraph, _service(_route_graph)]
RunsDep = Annotated[Runs, _service(lambda s: s.runs)]
HubDep = Annotated[Hub, _service(lambda s: s.hub)]
FileReadsDep = Annotated[FileSource, _service(lambda s: s.file_reads)]
AcksDep = Annotated[AckWriter, _service(lambda s: s.acks)]
BlobsDep = Annotated[BlobStore, _service(lambda s: s.blobs)]
DocumentsDep = Annotated[DocumentSource, _service(lambda s: s.documents)]
SettingsDep = Annotated[Settings, _service(lambda s: s.settings)]
PAGE_CEILING = 10_000
"""What the schema allows; LOM_MAX_PAGE (at most this) is what the server allows."""


def _page_size(default: int) -> Any:
    async def limit_param(
        settings: SettingsDep,
        limit: Annotated[
            int, Query(ge=1, le=PAGE_CEILING, description="Items a page (at most LOM_MAX_PAGE)")
        ] = default,
    ) -> int:
        if limit > settings.max_page:
            raise Invalid(f"at most {settings.max_page} items a page", loc=("limit",), part="query")
        return limit

    return Depends(limit_param)


PageSize = Annotated[int, _page_size(100)]
NodePageSize = Annotated[int, _page_size(50)]
Cursor = Annotated[
    str | None,
    Query(max_length=400, pattern=NO_NUL, description="The next_cursor of the page before"),
]
"""Where a list's page starts (see :mod:`lom.pages`)."""


def get_session(request: Request, database: DatabaseDep) -> Iterator[Session]:
    """The request's session, in the transaction the request owns.

    Scoped to the route function, so the transaction commits before the
    response is sent and a failed commit is never reported as success.
    """
    transaction = database.read if request.method in SAFE_METHODS else database.write
    with transaction() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session, scope="function")]


def get_write_session(database: DatabaseDep) -> Iterator[Session]:
    """A writing transaction whatever the method: for a GET that moves state on."""
    with database.write() as session:
        yield session


WriteSessionDep = Annotated[Session, Depends(get_write_session, scope="function")]


def parse_etags(value: str | None, *, weak: bool) -> frozenset[str] | None:
    """Entity tags of an If-Match / If-None-Match header; ``*`` stays ``*``.

    If-None-Match compares weakly, so ``W/"7.x"`` matches ``"7.x"`` (a proxy
    that compresses turns strong tags weak); If-Match compares strongly, so
    a weak tag there matches nothing (RFC 9110, 13.1.1 and 13.1.2).
    """
    if value is None:
        return None
    tags = set()
    for part in value.split(","):
        part = part.strip()
        if part.startswith("W/"):
            if not weak:
                continue
            part = part[2:]
        if part == "*":
            tags.add("*")
        elif len(part) >= 2 and part.startswith('"') and part.endswith('"'):
            tags.add(part[1:-1])
        elif part:
            tags.add(part)
    return frozenset(tags)


async def if_match(
    value: Annotated[str | None, Header(alias="If-Match")] = None,
) -> frozenset[str] | None:
    return parse_etags(value, weak=False)


async def if_none_match(
    value: Annotated[str | None, Header(alias="If-None-Match")] = None,
) -> frozenset[str] | None:
    return parse_etags(value, weak=True)


IfMatchDep = Annotated[frozenset[str] | None, Depends(if_match)]
IfNoneMatchDep = Annotated[frozenset[str] | None, Depends(if_none_match)]
