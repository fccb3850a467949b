"""Searching agents: sent from a node to find a route, a tag or the nearest feature of a kind."""

from __future__ import annotations

from fastapi import Request, Response

from api.auth import READ, CallerDep, require_nodes
from api.deps import AgentJobsDep, DatabaseDep, SessionDep, SettingsDep
from api.routes import links, location, resource_router
from lom.agents import AgentPublic, AgentTask
from lom.routing.budget import PER_REQUEST
from storage import quotas
from storage.runtime import agents

router = resource_router(prefix="/agents", tags=["agents"])


@router.post(
    "",
    status_code=201,
    responses={
        201: {
            "description": "The agent's result",
            "links": links("job_id", "getAgent"),
        },
        202: {"model": AgentPublic, "description": "Still searching: poll the job"},
    },
    dependencies=[READ],
)
def send_agent(
    task: AgentTask,
    request: Request,
    response: Response,
    database: DatabaseDep,
    jobs: AgentJobsDep,
    settings: SettingsDep,
    caller: CallerDep,
) -> AgentPublic:
    """Send an agent; answers when it is done, or with 202 and its progress if it takes long.

    The agent moves hop by hop, reading at each node only that node's LOM,
    cheapest first: its route costs the same as ``GET /routes`` finds.

    Sent by a token limited to some nodes (by id prefix or site), it walks
    only the nodes that token reaches: it never visits nor names another,
    and its job says ``limited_to_reach: true``.  Such a token may avoid any
    well-formed edge kind: whether an edge outside its reach has one is not
    its to learn, so an unknown kind is a 422 only for a token limited to
    nothing.  The job is its sender's: only the same token (or, for one sent
    without a token, whoever holds its random 128-bit id) reads it.

    An agent stops, exhausted, after ``LOM_AGENT_MAX_SECONDS`` of wall time
    or its budget of visits (at most ``LOM_AGENT_MAX_BUDGET``), whichever
    comes first.
    """
    with database.write() as session:  # the job is on record before it starts
        require_nodes(session, caller, {"from": task.start, "to": task.to})
        quotas.check_agent_jobs(
            session,
            caller.key,
            settings.max_agent_jobs_per_token,
            anonymous_limit=settings.anonymous_max_agent_jobs,
        )
        job_id, done = jobs.submit(session, task, sender=caller)
    jobs.start(
        job_id,
        task,
        task.budget or settings.agent_max_budget,
        reach=caller.reach,
        seconds=settings.agent_max_seconds,
    )
    finished = done.wait(settings.agent_wait_s)
    with database.read() as session:
        job = agents.get(session, job_id, caller)
    # the rate limiter's charge: the visits made by the time of the answer
    request.state.cost = 1.0 + job.visits / PER_REQUEST["agent"]
    response.headers["Location"] = location(request, "get_agent", job_id=job_id)
    if not finished or job.status == "running":
        response.status_code = 202
    return job


@router.get("/{job_id}", dependencies=[READ])
def get_agent(session: SessionDep, caller: CallerDep, job_id: str) -> AgentPublic:
    """An agent's status, visits so far and, once it stops, its result and trace.

    Only for the token that sent it: to any other caller, the same 404 as
    for no such job.
    """
    return agents.get(session, job_id, caller)
