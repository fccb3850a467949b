"""The chapter's experiments, rerun on the stored robot: results beside the chapter's figures."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query, Request

from api.auth import READ, CallerDep
from api.deps import DatabaseDep, ExperimentRunsDep, SettingsDep
from api.lane import run_costly
from api.routes import resource_router
from lom.experiments import ExperimentName, ExperimentPublic, ExperimentQuery
from lom.routing.budget import UNLIMITED, Budget

router = resource_router(prefix="/experiments", tags=["experiments"])


@router.get("", dependencies=[READ])
def list_experiments(
    runs: ExperimentRunsDep, caller: CallerDep
) -> dict[str, list[ExperimentPublic]]:
    """The last result of each experiment this server process has computed (of robots the
    caller reaches), most recent first; nothing is run to answer."""
    return {"items": runs.latest(caller)}


@router.get("/{name}", dependencies=[READ])
async def get_experiment(
    request: Request,
    database: DatabaseDep,
    runs: ExperimentRunsDep,
    caller: CallerDep,
    settings: SettingsDep,
    name: ExperimentName,
    query: Annotated[ExperimentQuery, Query()],
) -> ExperimentPublic:
    """Run (once; then cached) the gait, bandwidth or learning experiment.

    The same shapes as ``lom sim experiment``: every measured value beside
    the chapter's, and the series the viewer plots. A first request runs the
    simulations (about a second for gait and bandwidth, several for learning);
    one runs at a time, and a request that would wait over a minute gets 503.  A robot
    the token does not reach is answered as one not stored (404).

    It runs in the expensive lane under ``LOM_EXPERIMENT_MAX_SECONDS``
    (waiting included: over it, 503 saying to lower seconds, seeds or
    steps), and stops when the client disconnects.
    """
    budget = Budget(
        UNLIMITED,  # the query's maxima bound the work
        settings.experiment_max_seconds,
        kind="experiment",
        time_setting="LOM_EXPERIMENT_MAX_SECONDS",
        lower=("seeds", "steps") if name == "learning" else ("seconds",),
    )

    def run() -> ExperimentPublic:
        budget.check()
        with database.read() as session:  # the robot is read, then the session goes back
            key, parameters, compute = runs.plan(session, caller, name, query, budget)
        return runs.get(name, key, parameters, compute, budget)

    return await run_costly(request, budget, run, "experiments")
