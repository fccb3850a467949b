"""Simulation runs: create, start, pause, step, stop; lesions; a live stream (SSE, WebSocket)."""

from __future__ import annotations

import hashlib
from datetime import timedelta
from typing import Annotated, Any

from anyio import to_thread
from fastapi import Body, Header, Path, Query, Request, Response, WebSocket
from fastapi.responses import StreamingResponse

from api.auth import READ, SIM, CallerDep
from api.deps import DatabaseDep, HubDep, RunsDep, services_of
from api.media import JSON_ONLY
from api.routes import links, location, resource_router
from api.streams import (
    LastEventIdDep,
    event_socket,
    event_stream,
    parse_last_event_id,
    refuse,
    socket_caller,
)
from lom import sims
from lom.access import Act, Principal, RobotRef, allows
from lom.errors import Conflict, Invalid, LomError, NotFound
from lom.sims import LegName, LesionSet, SimCreate, SimPublic, SimStart, SimStep
from sim_bridge.forwarding import RunOp
from sim_bridge.runner import Runs
from storage import events
from storage.events import Entry
from storage.nodes import variables
from storage.sim_runs import no_run

router = resource_router(prefix="/sims", tags=["simulation"])
RunId = Annotated[str, Path(pattern=rf"^{sims.RUN_PREFIX}[0-9]{{1,9}}$", examples=[sims.run_id(1)])]
MAX_WINDOWS = 10_000
IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=128,
        pattern=r"^[!-~]+$",  # visible ASCII
        description="Names the call: the same call again with this key (a retry after a "
        "timeout, say) is answered as the first was, and not done twice",
    ),
]
OVERRIDE = {"model": -1, "off": 0, "on": 1}


RUN = (
    "getRun",
    "stepRun",
    "startRun",
    "pauseRun",
    "stopRun",
    "getRunBandwidth",
    "deleteRun",
)  # not the stream: it lasts as long as the run


@router.post(
    "",
    status_code=201,
    responses={201: {"description": "The run", "links": links("run_id", *RUN)}},
    dependencies=[SIM, *JSON_ONLY],
)
async def create_run(
    request: Request, runs: RunsDep, body: SimCreate, response: Response, caller: CallerDep
) -> SimPublic:
    """A run of the robot's nodes, each behaving as its performance model's reference says.
    This process leads it; any process answers for it."""
    caller.require_site(body.robot, loc=("robot",))
    run = await runs.create(body)
    response.headers["Location"] = location(request, "get_run", run_id=run.id)
    return run


@router.get("", dependencies=[READ])
async def list_runs(runs: RunsDep, caller: CallerDep) -> dict[str, list[SimPublic]]:
    """Every run of a robot the caller reaches."""
    found = await runs.listing(caller.sites if caller.limited else None)  # narrowed in SQL
    return {"items": [run for run in found if allows(caller, Act.read, RobotRef(run.robot))]}


@router.get("/{run_id}", dependencies=[READ])
async def get_run(runs: RunsDep, run_id: RunId) -> SimPublic:
    """The run's state, simulated time, legs (angles, contact, foot) and bandwidth so far."""
    return await runs.get(run_id)


@router.delete("/{run_id}", status_code=204, dependencies=[SIM])
async def delete_run(runs: RunsDep, run_id: RunId) -> Response:
    await runs.call(run_id, RunOp.delete)
    return Response(status_code=204)


@router.post("/{run_id}/start", dependencies=[SIM, *JSON_ONLY])
async def start_run(
    runs: RunsDep,
    run_id: RunId,
    body: Annotated[SimStart | None, Body()] = None,
    idempotency_key: IdempotencyKey = None,
) -> SimPublic:
    """Run in real time times ``speed``, or as fast as the machine allows (``"max"``)."""
    speed = (body or SimStart()).factor()
    key = call_key(run_id, RunOp.start, idempotency_key)
    return SimPublic.model_validate(await runs.call(run_id, RunOp.start, {"speed": speed}, key))


@router.post("/{run_id}/pause", dependencies=[SIM])
async def pause_run(
    runs: RunsDep, run_id: RunId, idempotency_key: IdempotencyKey = None
) -> SimPublic:
    key = call_key(run_id, RunOp.pause, idempotency_key)
    return SimPublic.model_validate(await runs.call(run_id, RunOp.pause, None, key))


@router.post("/{run_id}/stop", dependencies=[SIM])
async def stop_run(
    runs: RunsDep, run_id: RunId, idempotency_key: IdempotencyKey = None
) -> SimPublic:
    """Stop for good: the last frame is persisted, the run can be read but not restarted."""
    key = call_key(run_id, RunOp.stop, idempotency_key)
    return SimPublic.model_validate(await runs.call(run_id, RunOp.stop, None, key))


@router.post("/{run_id}/step", dependencies=[SIM, *JSON_ONLY])
async def step_run(
    runs: RunsDep, run_id: RunId, body: SimStep, idempotency_key: IdempotencyKey = None
) -> SimPublic:
    """Advance a run that is not running by ``ticks`` and persist where it ends (with an
    ``Idempotency-Key``, once: the same step again answers as the first did)."""
    key = call_key(run_id, RunOp.step, idempotency_key)
    return SimPublic.model_validate(await runs.call(run_id, RunOp.step, {"ticks": body.ticks}, key))


def call_key(run_id: str, op: RunOp, given: str | None) -> str | None:
    """A client's key, kept to its run and op (another run's answer is never returned)."""
    if given is None:
        return None
    return hashlib.sha256(f"{run_id}\n{op}\n{given}".encode()).hexdigest()[:32]


@router.get("/{run_id}/bandwidth", dependencies=[READ])
async def get_run_bandwidth(
    runs: RunsDep,
    run_id: RunId,
    window_s: Annotated[float, Query(ge=0.01, le=3600, allow_inf_nan=False)] = 1.0,
    since_s: Annotated[float, Query(ge=0, le=1e9, allow_inf_nan=False)] = 0.0,
) -> dict[str, Any]:
    """Channel use so far (a server run keeps its last ten minutes of packets; one that moved
    to another process, the ten seconds before it moved): per window, per node and per
    network variable; at most 10,000 windows."""
    run = await runs.get(run_id)
    count = max(0.0, run.sim_time_s - since_s) / window_s
    if count > MAX_WINDOWS:
        raise Invalid(
            f"that is {count:.0f} windows; ask for at most {MAX_WINDOWS} (a larger window_s "
            "or a later since_s)",
            loc=("window_s",),
        )
    found: dict[str, Any] = await runs.call(
        run_id, RunOp.bandwidth, {"window_s": window_s, "since_s": since_s}
    )
    return found


@router.put("/{run_id}/lesions/{leg}", dependencies=[SIM, *JSON_ONLY])
async def set_lesion(
    database: DatabaseDep,
    runs: RunsDep,
    run_id: RunId,
    leg: LegName,
    body: LesionSet,
    caller: CallerDep,
) -> SimPublic:
    """Override a leg's ground contact (``on``, ``off``) or hand it back to the model: the
    leg's ``nviGroundOvr``, written as any tool would write it."""
    run = await runs.get(run_id)
    if run.state in ("stopped", "failed"):  # a stopped run's nodes are no longer its to lesion
        raise Conflict(f"{run_id} has {run.state}; create a new run", loc=("id",))
    node = next((x.node for x in run.legs if x.leg == leg), None)
    if node is None:
        raise NotFound(f"{run_id} has no leg {leg}", loc=("leg",))
    state = OVERRIDE[body.contact]
    value = {"value": 100.0 if state == 1 else 0.0, "state": state}

    def write() -> None:
        with database.write() as session:
            variables.write_input(
                session,
                node,
                "nviGroundOvr",
                value,
                if_match=None,
                actor=caller,
                source="rest",
                max_future=timedelta(0),  # at the server's time: no time of its own
            )

    await to_thread.run_sync(write)
    return await runs.get(run_id)  # the write reaches the run as an event, before its next step


@router.get(
    "/{run_id}/stream",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
    dependencies=[READ],
)
async def stream_run(
    runs: RunsDep,
    hub: HubDep,
    caller: CallerDep,
    run_id: RunId,
    request: Request,
    resume: LastEventIdDep,
) -> StreamingResponse:
    """Server-sent events: ``pose`` (legs' angles, contact, feet) every frame, ``nv`` (the
    variables that changed), ``bandwidth`` (each simulated second) and ``state``, from
    whichever process leads the run.  Each has an id: a client that reconnects with
    ``Last-Event-ID`` gets what it missed first (the last ``LOM_EVENT_RETENTION_S``)."""
    first = await reachable_run(runs, caller, run_id)
    subscription = await hub.subscribe(_run_topics(first), after=resume)
    return event_stream(request, hub, subscription, first=_snapshot(first), keep=_run_event)


@router.websocket("/{run_id}/ws")
async def run_socket(websocket: WebSocket, run_id: str) -> None:
    """The stream's messages as JSON text frames: ``{"event", "id", "data"}``; resume with
    ``?last_event_id=``.  Refused as the stream is: a run the caller does not reach is closed
    4404 as a missing one."""
    services = services_of(websocket.app)
    runs, hub = services.runs, services.hub
    try:
        first = await reachable_run(runs, socket_caller(websocket), run_id)
        resume = parse_last_event_id(websocket.query_params.get("last_event_id"))
    except LomError as exc:
        await refuse(websocket, exc)
        return
    subscription = await hub.subscribe(_run_topics(first), after=resume)
    await websocket.accept()
    await event_socket(websocket, hub, subscription, first=_snapshot(first), keep=_run_event)


async def reachable_run(runs: Runs, caller: Principal, run_id: str) -> SimPublic:
    """The run, if ``caller`` reaches its robot: one it does not is as missing as one that is."""
    run = await runs.get(run_id)
    if not allows(caller, Act.read, RobotRef(run.robot)):
        raise no_run(run_id)
    return run


def _snapshot(run: SimPublic) -> dict[str, Any]:
    """A stream's first message: the run as it stands (no id: it is not in the log)."""
    return {"event": "state", "id": None, "data": run.model_dump(mode="json")}


def _run_topics(run: SimPublic) -> frozenset[str]:
    return frozenset({events.run_topic(run.id), *(events.node_topic(n) for n in run.nodes)})


RUN_KINDS = frozenset({"pose", "nv", "bandwidth", "state"})


def _run_event(entry: Entry) -> tuple[dict[str, Any] | None, bool]:
    """The stream's message for ``entry`` (None: not the stream's), and whether it ends it."""
    if entry.kind not in RUN_KINDS:
        return None, False
    data = entry.data
    if entry.kind == "nv":
        data = {k: v for k, v in data.items() if k in ("t", "values", "source")}
    ended = entry.kind == "state" and data.get("state") in ("stopped", "failed")
    return {"event": entry.kind, "id": entry.seq, "data": data}, ended
