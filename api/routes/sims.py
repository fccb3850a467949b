"""Simulation runs: create, start, pause, step, stop; lesions; a live stream (SSE, WebSocket)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Annotated, Any

import orjson
from anyio import to_thread
from fastapi import APIRouter, Body, Path, Query, Request, Response, WebSocket
from fastapi.responses import StreamingResponse

from api.auth import READ, SIM, CallerDep
from api.deps import RunsDep, WriteSessionDep
from api.media import JSON_ONLY
from api.routes import links
from lom.errors import Invalid, NotFound
from lom.sims import LegName, LesionSet, SimCreate, SimPublic, SimStart, SimStep
from sim_bridge.sim import bandwidth
from storage import variables

router = APIRouter(prefix="/sims", tags=["simulation"])
RunId = Annotated[str, Path(pattern=r"^sim-[0-9]{1,9}$", examples=["sim-1"])]
KEEPALIVE_S = 15.0
MAX_WINDOWS = 10_000
OVERRIDE = {"model": -1, "off": 0, "on": 1}


RUN = (
    "get_run_api_v1_sims__run_id__get",
    "step_run_api_v1_sims__run_id__step_post",
    "start_run_api_v1_sims__run_id__start_post",
    "pause_run_api_v1_sims__run_id__pause_post",
    "stop_run_api_v1_sims__run_id__stop_post",
    "run_bandwidth_api_v1_sims__run_id__bandwidth_get",
    "delete_run_api_v1_sims__run_id__delete",
)  # not the stream: it lasts as long as the run


@router.post(
    "",
    status_code=201,
    responses={201: {"description": "The run", "links": links("run_id", *RUN)}},
    dependencies=[SIM, *JSON_ONLY],
)
async def create_run(
    runs: RunsDep, body: SimCreate, response: Response, caller: CallerDep
) -> SimPublic:
    """A run of the robot's nodes, each behaving as its performance model's reference says."""
    caller.require_site(body.robot, loc=("robot",))
    run = await runs.create(body)
    response.headers["Location"] = f"/api/v1/sims/{run.id}"
    return run.public()


@router.get("", dependencies=[READ])
async def list_runs(runs: RunsDep, caller: CallerDep) -> dict[str, list[SimPublic]]:
    seen = (r for r in runs.runs.values() if not caller.limited or r.robot in caller.sites)
    return {"items": [run.public() for run in seen]}


@router.get("/{run_id}", dependencies=[READ])
async def get_run(runs: RunsDep, run_id: RunId) -> SimPublic:
    """The run's state, simulated time, legs (angles, contact, foot) and bandwidth so far."""
    return runs.get(run_id).public()


@router.delete("/{run_id}", status_code=204, dependencies=[SIM])
async def delete_run(runs: RunsDep, run_id: RunId) -> Response:
    runs.get(run_id)
    await runs.delete(run_id)
    return Response(status_code=204)


@router.post("/{run_id}/start", dependencies=[SIM, *JSON_ONLY])
async def start_run(
    runs: RunsDep, run_id: RunId, body: Annotated[SimStart | None, Body()] = None
) -> SimPublic:
    """Run in real time times ``speed``, or as fast as the machine allows (``"max"``)."""
    return runs.start(run_id, (body or SimStart()).factor()).public()


@router.post("/{run_id}/pause", dependencies=[SIM])
async def pause_run(runs: RunsDep, run_id: RunId) -> SimPublic:
    return (await runs.pause(run_id)).public()


@router.post("/{run_id}/stop", dependencies=[SIM])
async def stop_run(runs: RunsDep, run_id: RunId) -> SimPublic:
    """Stop for good: the last frame is persisted, the run can be read but not restarted."""
    return (await runs.stop(run_id)).public()


@router.post("/{run_id}/step", dependencies=[SIM, *JSON_ONLY])
async def step_run(runs: RunsDep, run_id: RunId, body: SimStep) -> SimPublic:
    """Advance a run that is not running by ``ticks`` and persist where it ends."""
    return (await runs.step(run_id, body.ticks)).public()


@router.get("/{run_id}/bandwidth", dependencies=[READ])
async def run_bandwidth(
    runs: RunsDep,
    run_id: RunId,
    window_s: Annotated[float, Query(ge=0.01, le=3600, allow_inf_nan=False)] = 1.0,
    since_s: Annotated[float, Query(ge=0, le=1e9, allow_inf_nan=False)] = 0.0,
) -> dict[str, Any]:
    """Channel use so far (a server run keeps its last ten minutes of packets): per window,
    per node and per network variable; at most 10,000 windows."""
    run = runs.get(run_id)
    count = max(0.0, run.sim.now - since_s) / window_s
    if count > MAX_WINDOWS:
        raise Invalid(
            f"that is {count:.0f} windows; ask for at most {MAX_WINDOWS} (a larger window_s "
            "or a later since_s)",
            loc=("window_s",),
        )

    def report() -> dict[str, Any]:
        with run.lock:
            found = bandwidth.report(run.sim.bus, window_s, since_s)
        return {
            "seconds": found.seconds,
            "window_s": found.window_s,
            "total": _usage(found.total),
            "peak_pct": found.peak_pct,
            "windows": [
                {
                    "start_s": w.start_s,
                    "packets": w.packets,
                    "bits": w.bits,
                    "utilisation_pct": w.utilisation_pct,
                }
                for w in found.windows
            ],
            "by_node": {k: _usage(u) for k, u in found.by_node.items()},
            "by_variable": {k: _usage(u) for k, u in found.by_variable.items()},
        }

    return await to_thread.run_sync(report)


@router.put("/{run_id}/lesions/{leg}", dependencies=[SIM, *JSON_ONLY])
def set_lesion(
    session: WriteSessionDep, runs: RunsDep, run_id: RunId, leg: LegName, body: LesionSet
) -> SimPublic:
    """Override a leg's ground contact (``on``, ``off``) or hand it back to the model: the
    leg's ``nviGroundOvr``, written as any tool would write it."""
    run = runs.live(run_id)  # a stopped run's nodes are no longer its to lesion
    node = next((x.node for x in run.sim.legs if x.leg == leg), None)
    if node is None:
        raise NotFound(f"{run_id} has no leg {leg}", loc=("leg",))
    state = OVERRIDE[body.contact]
    value = {"value": 100.0 if state == 1 else 0.0, "state": state}
    written, _ = variables.write_input(session, node, "nviGroundOvr", value, if_match=None)
    runs.write_input(node, "nviGroundOvr", written["value"])
    return run.public()


@router.get(
    "/{run_id}/stream",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
    dependencies=[READ],
)
async def stream_run(runs: RunsDep, run_id: RunId, request: Request) -> StreamingResponse:
    """Server-sent events: ``pose`` (legs' angles, contact, feet) every frame, ``nv`` (the
    variables that changed), ``bandwidth`` (each simulated second) and ``state``."""
    queue = runs.subscribe(run_id)
    first = runs.get(run_id).public()

    async def events() -> AsyncIterator[bytes]:
        try:
            yield _sse({"event": "state", "id": None, "data": first.model_dump(mode="json")})
            while not await request.is_disconnected():
                try:
                    message = await asyncio.wait_for(queue.get(), KEEPALIVE_S)
                except TimeoutError:
                    yield b": keep-alive\n\n"
                    continue
                yield _sse(message)
                if _ended(message):
                    break  # the run stopped or failed: nothing more will come
        finally:
            runs.unsubscribe(run_id, queue)

    return StreamingResponse(
        events(), media_type="text/event-stream", headers={"Cache-Control": "no-store"}
    )


@router.websocket("/{run_id}/ws")
async def run_socket(websocket: WebSocket, run_id: str) -> None:
    """The stream's messages as JSON text frames: ``{"event", "id", "data"}``."""
    runs = websocket.app.state.runs
    try:
        queue = runs.subscribe(run_id)  # before accepting: nothing can go between
    except NotFound:
        await websocket.close(code=4404, reason=f"no simulation run {run_id!r}")
        return
    first = runs.get(run_id).public().model_dump(mode="json")
    await websocket.accept()

    async def send() -> None:
        await websocket.send_text(
            orjson.dumps({"event": "state", "id": None, "data": first}).decode()
        )
        while True:
            message = await queue.get()
            await websocket.send_text(orjson.dumps(message).decode())
            if _ended(message):
                await websocket.close()
                return

    async def until_closed() -> None:
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass  # the socket is one-way: whatever the client sends is ignored

    sender = asyncio.create_task(send())
    closer = asyncio.create_task(until_closed())
    try:
        await asyncio.wait({sender, closer}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (sender, closer):
            task.cancel()
        runs.unsubscribe(run_id, queue)


def _ended(message: dict[str, Any]) -> bool:
    return message["event"] == "state" and message["data"].get("state") in ("stopped", "failed")


def _sse(message: dict[str, Any]) -> bytes:
    head = f"event: {message['event']}\n"
    if message.get("id") is not None:
        head += f"id: {message['id']}\n"
    return head.encode() + b"data: " + orjson.dumps(message["data"]) + b"\n\n"


def _usage(u: bandwidth.Usage) -> dict[str, Any]:
    return {
        "packets": u.packets,
        "bits": u.bits,
        "packets_per_s": u.packets_per_s,
        "utilisation_pct": u.utilisation_pct,
    }
