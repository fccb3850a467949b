"""Event-log subscriptions as server-sent events and as WebSocket messages.

Every message carries its entry's ``seq`` as its id.  A client that comes
back with that id (SSE: the ``Last-Event-ID`` header its EventSource sends by
itself; either: ``?last_event_id=``) gets the entries it missed from the log
first, then the live ones.  A client too slow to keep up is let go rather
than buffered for: its EventSource reconnects with its last id and replays.

A WebSocket runs no route dependencies, so its route asks what the SSE
twin's ``authorize`` asks itself: :func:`socket_caller` for the caller (the
token came in the Authorization header: browsers cannot send one, so the
viewer streams over SSE), and :func:`refuse` closes it as the twin would
answer, with 4000 plus the HTTP status (4401, 4403, 4404, 4422).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Annotated, Any

import orjson
from fastapi import Depends, Header, Query, Request, WebSocket
from fastapi.responses import StreamingResponse

from api import errors
from api.auth import demand
from lom.access import Principal
from lom.access import Scope as Grant
from lom.errors import Invalid, LomError
from storage.events import Entry
from storage.runtime.hub import Hub, Subscription

KEEPALIVE_S = 15.0
RETRY_MS = 1000
"""How soon an EventSource reconnects after the server let it go."""

Keep = Callable[[Entry], tuple[dict[str, Any] | None, bool]]
"""An entry's message for the stream (None: not for it), and whether it ends the stream."""


def parse_last_event_id(value: str | None) -> int | None:
    if value is None or value == "":
        return None
    if not (value.isascii() and value.isdigit()) or len(value) > 18:  # not "²"
        raise Invalid("an event id is the number a stream sent", loc=("last_event_id",))
    return int(value)


async def last_event_id(
    header: Annotated[str | None, Header(alias="Last-Event-ID")] = None,
    query: Annotated[
        str | None,
        Query(
            alias="last_event_id",
            max_length=18,
            description="Resume after this event id (as the Last-Event-ID header)",
        ),
    ] = None,
) -> int | None:
    return parse_last_event_id(query if query is not None else header)


LastEventIdDep = Annotated[int | None, Depends(last_event_id)]


def socket_caller(websocket: WebSocket) -> Principal:
    """The socket's caller, as :class:`api.auth.Authenticate` found it, if it may read."""
    principal: Principal = websocket.scope["state"]["principal"]
    demand(principal, Grant.read)
    return principal


async def refuse(websocket: WebSocket, exc: LomError) -> None:
    """Close a socket not yet accepted with what its SSE twin would answer."""
    await websocket.close(code=4000 + errors.status_for(exc), reason=exc.message[:120])


def event_stream(
    request: Request,
    hub: Hub,
    subscription: Subscription,
    *,
    first: dict[str, Any] | None,
    keep: Keep,
) -> StreamingResponse:
    async def messages() -> AsyncIterator[bytes]:
        try:
            yield f"retry: {RETRY_MS}\n\n".encode()
            if first is not None:
                yield sse(first)
            while not await request.is_disconnected():
                try:
                    entry = await subscription.get(KEEPALIVE_S)
                except TimeoutError:
                    yield b": keep-alive\n\n"
                    continue
                if entry is None:
                    return  # lagged, or the server is stopping: the client resumes
                message, ended = keep(entry)
                if message is not None:
                    yield sse(message)
                if ended:
                    return
        finally:
            hub.unsubscribe(subscription)

    return StreamingResponse(
        messages(), media_type="text/event-stream", headers={"Cache-Control": "no-store"}
    )


async def event_socket(
    websocket: WebSocket,
    hub: Hub,
    subscription: Subscription,
    *,
    first: dict[str, Any] | None,
    keep: Keep,
) -> None:
    """Send the subscription's messages until it ends or the client goes (already accepted)."""

    async def send() -> None:
        if first is not None:
            await websocket.send_text(orjson.dumps(first).decode())
        async for entry in subscription:
            message, ended = keep(entry)
            if message is not None:
                await websocket.send_text(orjson.dumps(message).decode())
            if ended:
                break
        await websocket.close()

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
        hub.unsubscribe(subscription)


def sse(message: dict[str, Any]) -> bytes:
    head = f"event: {message['event']}\n"
    if message.get("id") is not None:
        head += f"id: {message['id']}\n"
    return head.encode() + b"data: " + orjson.dumps(message["data"]) + b"\n\n"
