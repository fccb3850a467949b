"""Node events, live: what changed in the nodes' models and variables, from every process."""

from __future__ import annotations

import re
from typing import Annotated, Any

from anyio import to_thread
from fastapi import APIRouter, Query, Request, WebSocket
from fastapi.responses import StreamingResponse

from api.auth import READ, CallerDep, require_nodes
from api.deps import DatabaseDep, HubDep
from api.streams import LastEventIdDep, event_socket, event_stream, parse_last_event_id
from lom.access import Principal
from lom.errors import Invalid
from lom.types import NODE_ID_PATTERN
from storage import events
from storage.db import Database
from storage.events import Entry
from storage.hub import Hub

router = APIRouter(prefix="/events", tags=["events"])
MAX_NODES = 100
NODE_KINDS = frozenset({"lom", "nv"})
Nodes = Annotated[
    list[str],
    Query(
        alias="node",
        min_length=1,
        max_length=MAX_NODES,
        description="A node to follow (repeat for more, at most 100)",
    ),
]


@router.get(
    "",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
    dependencies=[READ],
)
async def stream_events(
    database: DatabaseDep,
    hub: HubDep,
    caller: CallerDep,
    request: Request,
    node: Nodes,
    resume: LastEventIdDep,
) -> StreamingResponse:
    """Server-sent events for the nodes named: ``lom`` (a model changed: the new revision and
    ETag, or ``deleted``) and ``nv`` (variables written, by a request or a simulation), in
    commit order, whichever process served the write.  Reconnect with ``Last-Event-ID`` (or
    ``?last_event_id=``) to get what was missed, as far back as ``LOM_EVENT_RETENTION_S``."""
    topics = await _topics(database, caller, node)
    subscription = await hub.subscribe(topics, after=resume)
    return event_stream(request, hub, subscription, first=None, keep=_node_event)


@router.websocket("/ws")
async def events_socket(websocket: WebSocket) -> None:
    """The same events as JSON text frames ``{"event", "id", "data"}``: ``?node=`` (repeated)
    and ``?last_event_id=``.  Reads need no token here, so a server whose reads need one
    refuses it (4401): browsers cannot send a WebSocket a header."""
    if websocket.app.state.settings.reads_need_token:
        await websocket.close(code=4401, reason="reads need a token: use the SSE stream")
        return
    hub: Hub = websocket.app.state.hub
    named = websocket.query_params.getlist("node")
    try:
        topics = _checked(named)
        resume = parse_last_event_id(websocket.query_params.get("last_event_id"))
    except Invalid as exc:
        await websocket.close(code=4422, reason=exc.message[:120])
        return
    subscription = await hub.subscribe(topics, after=resume)
    await websocket.accept()
    await event_socket(websocket, hub, subscription, first=None, keep=_node_event)


async def _topics(database: Database, caller: Principal, named: list[str]) -> frozenset[str]:
    topics = _checked(named)
    if caller.limited:

        def check() -> None:
            with database.read() as session:
                for n in named:
                    require_nodes(session, caller, {"node": n})

        await to_thread.run_sync(check)
    return topics


def _checked(named: list[str]) -> frozenset[str]:
    if not 1 <= len(named) <= MAX_NODES:
        raise Invalid(f"follow 1 to {MAX_NODES} nodes", loc=("node",))
    for node_id in named:
        if not re.fullmatch(NODE_ID_PATTERN, node_id):
            raise Invalid(f"{node_id!r} is not a node id", loc=("node",))
    return frozenset(events.node_topic(n) for n in named)


def _node_event(entry: Entry) -> tuple[dict[str, Any] | None, bool]:
    if entry.kind not in NODE_KINDS:
        return None, False
    return {"event": entry.kind, "id": entry.seq, "data": entry.data}, False
