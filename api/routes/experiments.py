"""The chapter's experiments, rerun on the stored robot: results beside the chapter's figures."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from api.auth import READ, CallerDep
from api.deps import DatabaseDep, ExperimentRunsDep
from lom.experiments import ExperimentName, ExperimentPublic, ExperimentQuery

router = APIRouter(prefix="/experiments", tags=["experiments"])


@router.get("/{name}", dependencies=[READ])
def get_experiment(
    database: DatabaseDep,
    runs: ExperimentRunsDep,
    caller: CallerDep,
    name: ExperimentName,
    query: Annotated[ExperimentQuery, Query()],
) -> ExperimentPublic:
    """Run (once; then cached) the gait, bandwidth or learning experiment.

    The same shapes as ``lom sim experiment``: every measured value beside
    the chapter's, and the series the viewer plots. A first request runs the
    simulations (about a second for gait and bandwidth, several for learning);
    one runs at a time, and a request that would wait over a minute gets 503.  A robot
    the token does not reach is answered as one not stored (404).
    """
    with database.read() as session:  # the robot is read, then the session goes back
        key, parameters, compute = runs.plan(session, caller, name, query)
    return runs.get(name, key, parameters, compute)
