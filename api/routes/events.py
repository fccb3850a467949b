"""Node events, live: what changed in the nodes' models and variables, from every process."""

from __future__ import annotations

import re
from typing import Annotated, Any

from anyio import to_thread
from fastapi import Query, Request, WebSocket
from fastapi.responses import StreamingResponse

from api.auth import READ, CallerDep, require_nodes
from api.deps import DatabaseDep, HubDep, services_of
from api.routes import resource_router
from api.streams import (
    Keep,
    LastEventIdDep,
    event_socket,
    event_stream,
    parse_last_event_id,
    refuse,
    socket_caller,
)
from lom.access import Act, Principal, RobotRef, allows
from lom.errors import Invalid, LomError
from lom.types import NODE_ID_PATTERN
from storage import events
from storage.db import Database
from storage.events import Entry

router = resource_router(prefix="/events", tags=["events"])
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
    ``?last_event_id=``) to get what was missed, as far back as ``LOM_EVENT_RETENTION_S``.

    A token limited to some nodes follows only nodes it reaches, checked as the stream
    opens; its stream ends after a ``lom`` event that could take a followed node out of its
    reach (model ``node`` or ``import``, or ``deleted``), and its reconnection is checked
    again.  An ``nv`` event of a simulation names its ``run`` only to a caller that reaches
    the run's robot."""
    topics = await _topics(database, caller, node)
    subscription = await hub.subscribe(topics, after=resume)
    return event_stream(request, hub, subscription, first=None, keep=_node_events(caller))


@router.websocket("/ws")
async def events_socket(websocket: WebSocket) -> None:
    """The same events as JSON text frames ``{"event", "id", "data"}``: ``?node=`` (repeated)
    and ``?last_event_id=``.  Refused as the stream is (4401, 4422, 4403 for a node out of
    reach); a token goes in the Authorization header, which browsers cannot send a WebSocket:
    the viewer uses the stream.  A limited token's socket is closed (1000) where its stream
    would end: reconnect with ``?last_event_id=`` to be checked again."""
    services = services_of(websocket.app)
    database, hub = services.database, services.hub
    try:
        caller = socket_caller(websocket)
        resume = parse_last_event_id(websocket.query_params.get("last_event_id"))
        topics = await _topics(database, caller, websocket.query_params.getlist("node"))
    except LomError as exc:
        await refuse(websocket, exc)
        return
    subscription = await hub.subscribe(topics, after=resume)
    await websocket.accept()
    await event_socket(websocket, hub, subscription, first=None, keep=_node_events(caller))


async def _topics(database: Database, caller: Principal, named: list[str]) -> frozenset[str]:
    """The topics of the nodes ``named``: each a node id, each one ``caller`` reaches."""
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


def _node_events(caller: Principal) -> Keep:
    """How ``caller``'s stream of node events says each entry, and whether one ends it.

    Reach is checked when a stream opens, and a node's site can change under
    an open one: so a limited caller's stream ends, once it has sent the
    ``lom`` event, at any change that could take a followed node out of its
    reach (its top-level fields, where its site is: model ``node``; an
    import; a deletion).  The client reconnects (an EventSource does so by
    itself, with ``Last-Event-ID``) and is checked again.  Its other ``lom``
    events (a variable written: model ``control``) keep it open.
    """

    def keep(entry: Entry) -> tuple[dict[str, Any] | None, bool]:
        if entry.kind not in NODE_KINDS:
            return None, False
        data = _shown(caller, entry)
        ended = caller.limited and entry.kind == "lom" and _may_move(entry.data)
        return {"event": entry.kind, "id": entry.seq, "data": data}, ended

    return keep


REACH_MODELS = frozenset({"node", "import"})
"""The ``lom`` events' models whose change may move a node out of a caller's reach."""


def _may_move(data: dict[str, Any]) -> bool:
    return bool(data.get("deleted")) or data.get("model") in REACH_MODELS


def _shown(caller: Principal, entry: Entry) -> dict[str, Any]:
    """The entry's data as ``caller`` may see it.

    A simulation's ``nv`` event names its run and robot: the run is a robot's,
    reached by the robot's site, not by its leg nodes, so a caller that does
    not reach the robot is not told the run (nor, with no robot named, is
    any limited caller).  The robot itself is for this check only.
    """
    data = entry.data
    if entry.kind != "nv" or not ({"run", "robot"} & data.keys()):
        return data
    robot = data.get("robot")
    shown = {k: v for k, v in data.items() if k != "robot"}
    told = not caller.limited  # a run's event naming no robot: only the unlimited are told
    if robot is not None:
        told = allows(caller, Act.read, RobotRef(str(robot)))
    if not told:
        shown.pop("run", None)
    return shown
