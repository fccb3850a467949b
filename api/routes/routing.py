"""Least-difficulty routes between nodes, over the site's adjacency models."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query, Request

from api.auth import READ, CallerDep, require_nodes
from api.deps import DatabaseDep, RouteGraphDep, SessionDep, SettingsDep
from api.lane import run_costly
from api.routes import resource_router
from lom.routing.answers import MAX_HOPS, MAX_K, RouteAnswer, RouteGraphPublic
from lom.routing.budget import Budget
from lom.routing.search import Constraints
from lom.types import NodeId
from storage.config import Settings
from storage.runtime import route_search

router = resource_router(prefix="/routes", tags=["routes"])


def kinds(value: str | None) -> frozenset[str]:
    return frozenset(k.strip() for k in (value or "").split(",") if k.strip())


def route_budget(settings: Settings) -> Budget:
    """One route request's allowance, from LOM_ROUTE_MAX_WORK and LOM_ROUTE_MAX_SECONDS."""
    return Budget(
        settings.route_max_work,
        settings.route_max_seconds,
        kind="route",
        work_setting="LOM_ROUTE_MAX_WORK",
        time_setting="LOM_ROUTE_MAX_SECONDS",
        lower=("k", "max_hops"),
    )


@router.get("", dependencies=[READ])
async def find_route(
    request: Request,
    database: DatabaseDep,
    graphs: RouteGraphDep,
    caller: CallerDep,
    settings: SettingsDep,
    start: Annotated[NodeId, Query(alias="from", description="Node to start at")],
    end: Annotated[NodeId, Query(alias="to", description="Node to reach")],
    step_free: Annotated[bool, Query(description="Only step-free edges: no stairs")] = False,
    avoid: Annotated[
        str | None,
        Query(
            description="Edge kinds not to use, comma-separated (stairs,lift)",
            pattern=r"^[a-z0-9_,-]*$",
            max_length=1000,
        ),
    ] = None,
    max_hops: Annotated[
        int | None, Query(ge=1, le=MAX_HOPS, description="Most legs a route may have")
    ] = None,
    k: Annotated[int, Query(ge=1, le=MAX_K, description="How many best loopless routes")] = 1,
) -> RouteAnswer:
    """The least-difficulty route (or the ``k`` best), with its legs and spoken steps.

    Exact: the cost is the least sum of difficulties under the constraints.
    Out-of-service nodes are never passed.  With no route, a 422 names the
    constraint that cut it off.

    For a token limited to some nodes (by id prefix or site), the search
    uses only the nodes it reaches, as if no other existed: a route through
    any other is not found, and the 422 is then the one for no route at
    all, naming and counting no node outside its reach.  The answer says
    ``limited_to_reach: true``.  Such a token may ``avoid`` any well-formed
    edge kind: whether an edge outside its reach has one is not its to learn,
    so an unknown kind is a 422 only for a token limited to nothing.

    The search runs under a budget of work (``LOM_ROUTE_MAX_WORK``: over
    it, 422 with ``limit`` and what to ``lower``, k or max_hops) and of wall
    time (``LOM_ROUTE_MAX_SECONDS``, waiting for a turn included: 503), and
    stops when the client disconnects.
    """
    budget = route_budget(settings)
    constraints = Constraints(step_free=step_free, avoid=kinds(avoid), max_hops=max_hops)

    def search() -> RouteAnswer:
        budget.check()  # it may have waited out its time, or its client, in the queue
        with database.read() as session:
            require_nodes(session, caller, {"from": start, "to": end})
            return route_search.route(
                session, graphs, start, end, constraints, k=k, reach=caller.reach, budget=budget
            )

    return await run_costly(request, budget, search)


@router.get("/graph", dependencies=[READ])
def get_route_graph(
    session: SessionDep, graphs: RouteGraphDep, caller: CallerDep
) -> RouteGraphPublic:
    """The in-memory graph the searches use: its revision, size and landmarks.

    For a token limited to some nodes, the nodes it reaches and the arcs
    between them only (``limited_to_reach: true``); what would tell the
    whole graph's size (landmarks, memory) is null.
    """
    status = graphs.status(session, caller.reach)
    return RouteGraphPublic.model_validate(status, from_attributes=True)
