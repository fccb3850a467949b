"""Dependencies, as named aliases; tests swap them with ``app.dependency_overrides``."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import Depends, Header, Query, Request
from sqlalchemy.orm import Session

from lom.errors import Invalid
from lom.types import NO_NUL
from sim_bridge.experiment_runs import ExperimentRuns
from sim_bridge.runner import Runs
from storage.acks import Acks
from storage.agents import AgentJobs
from storage.blobs import BlobStore
from storage.config import Settings
from storage.db import Database
from storage.documents import DocumentReader
from storage.file_reads import FileReads
from storage.hub import Hub
from storage.route_graph import RouteGraph

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


# Dependencies that never block are ``async def``: a plain ``def`` costs a
# hand-off to a worker thread on every request.


async def get_database(request: Request) -> Database:
    database: Database = request.app.state.database
    return database


async def get_documents(request: Request) -> DocumentReader:
    documents: DocumentReader = request.app.state.documents
    return documents


async def get_blobs(request: Request) -> BlobStore:
    blobs: BlobStore = request.app.state.blobs
    return blobs


async def get_file_reads(request: Request) -> FileReads:
    reads: FileReads = request.app.state.file_reads
    return reads


async def get_acks(request: Request) -> Acks:
    acks: Acks = request.app.state.acks
    return acks


async def get_runs(request: Request) -> Runs:
    runs: Runs = request.app.state.runs
    return runs


async def get_hub(request: Request) -> Hub:
    hub: Hub = request.app.state.hub
    return hub


async def get_route_graph(request: Request) -> RouteGraph:
    graphs: RouteGraph = request.app.state.route_graph
    return graphs


async def get_agent_jobs(request: Request) -> AgentJobs:
    jobs: AgentJobs = request.app.state.agent_jobs
    return jobs


async def get_experiment_runs(request: Request) -> ExperimentRuns:
    runs: ExperimentRuns = request.app.state.experiment_runs
    return runs


DatabaseDep = Annotated[Database, Depends(get_database)]
ExperimentRunsDep = Annotated[ExperimentRuns, Depends(get_experiment_runs)]
AgentJobsDep = Annotated[AgentJobs, Depends(get_agent_jobs)]
RouteGraphDep = Annotated[RouteGraph, Depends(get_route_graph)]
RunsDep = Annotated[Runs, Depends(get_runs)]
HubDep = Annotated[Hub, Depends(get_hub)]
FileReadsDep = Annotated[FileReads, Depends(get_file_reads)]
AcksDep = Annotated[Acks, Depends(get_acks)]
BlobsDep = Annotated[BlobStore, Depends(get_blobs)]
DocumentsDep = Annotated[DocumentReader, Depends(get_documents)]


async def _settings(request: Request) -> Settings:
    """The settings the app was built with (create_app's, else the environment's)."""
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(_settings)]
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
