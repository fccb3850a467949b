"""The MQTT bridge: values and poses out to a broker, input writes in, checked as REST checks them.

Out, published by one process only (the holder of the bridge's lease), so a
subscriber gets each message once however many processes serve:

    <prefix>/<node>/nv/<name>   {"value", "source", "t", "id"}        retained
    <prefix>/<node>/pose        {"t", "log_t", "alpha", "beta", "contact",
                                 "state", "foot", "run", "id"}         retained
    <prefix>/<node>/lom         {"revision", "etag", "model", "id"} or {"deleted": true}

In, taken by the same process, in the order they came (those that have come
together, up to ``TAKE_AT_ONCE``, written in one transaction), so a device's
writes land in the order it sent them (a shared subscription would spread
them over processes, and a later write could commit first):

    <prefix>/<node>/nv/<name>/set       an input, set (the ``write`` scope)
    <prefix>/<node>/nv/<name>/report    an output, reported by its device (``report``)

The payload is the value as JSON, or ``{"value": ..., "token": "lom_..."}``;
the token may instead come as the MQTT 5 user property ``authorization``
(``Bearer lom_...``).  A message needs its scope and the node within the
token's reach, and is validated, delivered and kept in the variable's series
as an item of ``POST /values`` is (storage.values), so a leg's
``nviGroundOvr`` sets a lesion on a run whichever process leads it.  The
answer goes to the request's MQTT 5 response topic (with its correlation
data) or else to ``.../set/result`` (``.../report/result``):
``{"ok": true, "value", "etag", "delivered_to"}`` or an RFC 9457 problem.

Messages out are queued (``LOM_MQTT_OUTBOX`` at most, the oldest dropped and
counted in ``GET /health``) while the broker is away; the bridge reconnects
every ``RECONNECT_S``.  Every process tries for the lease each
``LEASE_EVERY_S``.

The set messages are taken on a connection of their own, the *inbox*, that
only the lease's holder opens: with one client id for every process (from
the prefix), ``clean_start`` off and a session expiry
(``LOM_MQTT_SESSION_EXPIRY_S``), subscribed at QoS 1.  The broker keeps that
session while nobody holds the lease (a leader just died, the next one has
not come yet), queues the sets sent meanwhile, and hands them, in the order
they came, to whichever process connects with that id next.  A set is
acknowledged to the broker only once it is written and its answer sent
ahead of the acknowledgement, so one taken by a process that died before
answering comes again to the next.
(A shared subscription would spread one device's writes over processes, and
a table in the database would need the broker's messages taken by someone
first: neither keeps a device's order through a lease change by itself.)
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import re
import secrets
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import timedelta
from typing import Any
from urllib.parse import urlsplit

import aiomqtt
import anyio
import orjson
from paho.mqtt import client as mqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from sqlalchemy.exc import SQLAlchemyError

from api.auth import demand, require_nodes
from api.errors import status_for
from api.problems import problem_body
from lom.access import Principal, Scope
from lom.errors import LomError, Malformed, Unauthenticated, Unavailable
from lom.types import IDENTIFIER_PATTERN, NODE_ID_PATTERN
from storage import values
from storage.config import Settings
from storage.db import Database
from storage.events import Entry
from storage.runtime.hub import Hub
from storage.runtime.leases import BRIDGE, Leases
from storage.runtime.waited import run_to_end
from storage.tokens import TokenBook
from storage.types import utcnow
from storage.values import Direction

log = logging.getLogger(__name__)

RECONNECT_S = 1.0
LEASE_EVERY_S = 1.0
ANSWER_S = 10.0
"""The longest the messages in hand may hold up a shutdown, written and answered."""
PUBLISH_AT_ONCE = 1000
"""Events taken from the outbox to publish together (:func:`_publish_all`): a batch of
values is an event a node."""
TAKE_AT_ONCE = 500
"""Messages the inbox takes together, those that have come: written in one transaction,
answered, then acknowledged, in order.  One message at a time would wait a round trip
to the broker each (it sends the next once the last is acknowledged, or its window of
unacknowledged messages is full)."""


class Bridge:
    def __init__(
        self,
        url: str,
        prefix: str,
        *,
        database: Database,
        hub: Hub,
        tokens: TokenBook,
        leases: Leases,
        settings: Settings | None = None,
    ) -> None:
        settings = settings or Settings()
        parts = urlsplit(url)
        self.host, self.port = parts.hostname or "127.0.0.1", parts.port or 1883
        self.prefix = prefix
        self.database = database
        self.hub = hub
        self.tokens = tokens
        self.leases = leases
        self.outbox: asyncio.Queue[Entry] = asyncio.Queue(settings.mqtt_outbox)
        self.dropped = 0
        """Messages out dropped, the oldest first, while the broker was away."""
        self.rejected = 0
        """Set messages answered with a problem (refused, or the database away)."""
        self.session_expiry_s = settings.mqtt_session_expiry_s
        self.max_future_s = settings.values_max_future_s
        self.inbox_id = "lom-inbox-" + hashlib.sha256(prefix.encode()).hexdigest()[:16]
        """The client id of the inbox, the same in every process serving this prefix."""
        self.connected = asyncio.Event()
        self.leading = False
        self._task: asyncio.Task[None] | None = None
        self._inbox: asyncio.Task[None] | None = None
        self._set = re.compile(
            rf"^{re.escape(prefix)}/(?P<node>[^/]+)/nv/(?P<name>[^/]+)/(?P<verb>set|report)$"
        )

    def status(self) -> str:
        """``leading`` (publishing and taking writes), ``connected`` (another process leads),
        or ``away`` (no broker)."""
        if not self.connected.is_set():
            return "away"
        return "leading" if self.leading else "connected"

    async def start(self) -> None:
        self.hub.listen(_wanted, self._queue)
        self._task = asyncio.get_running_loop().create_task(self._run_forever())

    async def aclose(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        await self._close_inbox()

    def _queue(self, entry: Entry) -> None:
        if self.outbox.full():  # a broker away for long: the newest state matters most
            self.outbox.get_nowait()
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                log.warning("the MQTT outbox is full: %d messages dropped", self.dropped)
        self.outbox.put_nowait(entry)

    async def _run_forever(self) -> None:
        while True:
            try:
                async with aiomqtt.Client(
                    self.host,
                    self.port,
                    identifier=f"lom-{secrets.token_hex(6)}",
                    protocol=aiomqtt.ProtocolVersion.V5,
                ) as client:
                    self.connected.set()
                    self.leading = False  # a new session: subscribe afresh when leading
                    async with asyncio.TaskGroup() as group:
                        group.create_task(self._lead())
                        group.create_task(self._publish(client))
            except* aiomqtt.MqttError as exc:
                self.connected.clear()
                self.leading = False
                await self._close_inbox()
                log.warning("the MQTT bridge lost %s:%s: %s", self.host, self.port, exc)
                await asyncio.sleep(RECONNECT_S)

    # -- out -------------------------------------------------------------------------------

    async def _lead(self) -> None:
        while True:
            try:
                leading = await run_to_end(self.leases.acquire, BRIDGE)
            except Unavailable as exc:  # the database is away: lead nothing until it is back
                log.warning("the MQTT bridge's lease cannot be checked: %s", exc)
                leading = False
            if leading and (self._inbox is None or self._inbox.done()):
                self._inbox = asyncio.get_running_loop().create_task(self._take_forever())
            elif not leading and self._inbox is not None:  # the lease went with its connection
                await self._close_inbox()
            self.leading = leading
            await asyncio.sleep(LEASE_EVERY_S)

    async def _close_inbox(self) -> None:
        """Close the inbox after the set in hand: the broker keeps the rest for the next."""
        task, self._inbox = self._inbox, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _publish(self, client: aiomqtt.Client) -> None:
        while True:
            entries = [await self.outbox.get()]
            while len(entries) < PUBLISH_AT_ONCE and not self.outbox.empty():
                entries.append(self.outbox.get_nowait())
            if not self.leading:
                continue  # another process publishes
            messages = [message for entry in entries for message in self.messages(entry)]
            if messages:
                await _publish_all(client, messages)

    def messages(self, entry: Entry) -> list[tuple[str, dict[str, Any], bool]]:
        """The MQTT messages an event becomes: ``(topic, payload, retain)``."""
        p, data = self.prefix, entry.data
        out: list[tuple[str, dict[str, Any], bool]] = []
        if entry.kind == "nv":
            for node, of_node in data.get("values", {}).items():
                for name, value in of_node.items():
                    body = {"value": value, "source": data.get("source"), "id": entry.seq}
                    if "t" in data:
                        body["t"] = data["t"]
                    out.append((f"{p}/{node}/nv/{name}", body, True))
        elif entry.kind == "pose":
            run = entry.topic.removeprefix("run/")
            for leg in data.get("legs", ()):
                body = {k: v for k, v in leg.items() if k != "node"}
                body.update(t=data["t"], log_t=data["log_t"], run=run, id=entry.seq)
                out.append((f"{p}/{leg['node']}/pose", body, True))
        elif entry.kind == "lom":
            body = {k: v for k, v in data.items() if k != "node"}
            out.append((f"{p}/{data['node']}/lom", {**body, "id": entry.seq}, False))
        return out

    # -- in --------------------------------------------------------------------------------

    async def _take_forever(self) -> None:
        while True:
            try:
                await self._take()
            except aiomqtt.MqttError as exc:
                log.warning("the MQTT bridge's inbox lost the broker: %s", exc)
                await asyncio.sleep(RECONNECT_S)

    async def _take(self) -> None:
        connect = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
        connect.SessionExpiryInterval = self.session_expiry_s
        inbox = aiomqtt.Client(
            self.host,
            self.port,
            identifier=self.inbox_id,
            protocol=aiomqtt.ProtocolVersion.V5,
            clean_start=False,
            properties=connect,
            max_inflight_messages=TAKE_AT_ONCE,
        )
        inbox._client.manual_ack_set(True)  # acknowledged once answered, not on arrival
        inbox.pending_calls_threshold = 2 * TAKE_AT_ONCE  # a take's replies: not a backlog
        async with inbox:
            for verb in _VERBS:
                await inbox.subscribe(f"{self.prefix}/+/nv/+/{verb}", qos=1)
            messages = inbox.messages
            async for message in messages:
                taken = [message]
                while len(taken) < TAKE_AT_ONCE and len(messages):
                    taken.append(await anext(messages))
                # a shutdown or a lost lease waits for the messages in hand: written,
                # answered and acknowledged, or (past ANSWER_S) not acknowledged, so they
                # come again
                with anyio.move_on_after(ANSWER_S, shield=True):
                    await self._answer(inbox, taken)

    async def _answer(self, client: aiomqtt.Client, messages: list[aiomqtt.Message]) -> None:
        writes: list[tuple[aiomqtt.Message, _Write]] = []
        for message in messages:
            found = self._set.match(message.topic.value)
            if found is not None:
                raw = message.payload
                payload = bytes(raw) if isinstance(raw, bytes | bytearray) else str(raw).encode()
                writes.append(
                    (
                        message,
                        _Write(
                            found["node"],
                            found["name"],
                            payload,
                            _user_token(message.properties),
                            message.topic.value,
                            found["verb"],
                        ),
                    )
                )
        answers = await self.write([write for _, write in writes])
        replies = []
        for (message, _), answer in zip(writes, answers, strict=True):
            if answer.get("ok") is not True:
                self.rejected += 1
            properties = message.properties
            reply = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
            topic = message.topic.value
            where = str(getattr(properties, "ResponseTopic", "") or f"{topic}/result")
            correlation = getattr(properties, "CorrelationData", None)
            if correlation:
                reply.CorrelationData = correlation
            replies.append(
                asyncio.ensure_future(
                    client.publish(where, orjson.dumps(answer), qos=1, properties=reply)
                )
            )
        # each reply's task hands it to the client, which sends it at once (its window of
        # replies unacknowledged is as wide as a take); each message's acknowledgement
        # follows them on the connection, so the broker holds a reply before it drops a set
        await asyncio.sleep(0)
        for message in messages:
            if message.qos > 0:
                client._client.ack(message.mid, message.qos)
        await asyncio.gather(*replies)

    async def write(self, writes: list[_Write]) -> list[dict[str, Any]]:
        """``.../set`` and ``.../report`` messages, each checked and written as ``POST
        /values`` writes an item, all in one transaction: each one's answer."""
        answers: list[dict[str, Any] | None] = [None] * len(writes)
        parsed: list[tuple[int, _Write, Any, str | None]] = []
        for index, write in enumerate(writes):
            try:
                value, token = _parsed(write.payload, write.token)
                if not re.fullmatch(NODE_ID_PATTERN, write.node):
                    raise Malformed(f"{write.node!r} is not a node id", loc=("node",))
                if not re.fullmatch(IDENTIFIER_PATTERN, write.name):
                    raise Malformed(
                        f"{write.name!r} is not a network variable's name", loc=("name",)
                    )
                parsed.append((index, write, value, token))
            except LomError as exc:
                answers[index] = _problem(exc, write.topic)
        if parsed:
            try:
                written = await run_to_end(self._write, parsed)
            except SQLAlchemyError as exc:  # the database is away: the devices may try again
                log.warning("%d MQTT writes failed: %s", len(parsed), exc)
                refused = problem_body(503, "the database cannot be written now", kind=Unavailable)
                written = [(index, refused) for index, *_ in parsed]
            for index, answer in written:
                answers[index] = answer
        done = [answer for answer in answers if answer is not None]
        assert len(done) == len(writes), "every write is answered, in its place"
        return done

    def _write(
        self, parsed: list[tuple[int, _Write, Any, str | None]]
    ) -> list[tuple[int, dict[str, Any]]]:
        """Write the messages ``parsed`` in one transaction: ``(index, answer)`` for each.

        Messages in a row of one token and verb go as one batch, unless one sets a
        variable again: each value set then stays an event (and a message out) of its
        own, at a time of its own, as it would have been alone."""
        out: list[tuple[int, dict[str, Any]]] = []
        now = utcnow()
        with self.database.write() as session:
            for (token, verb), group in _batches(parsed):
                scope, direction = _VERBS[verb]
                kept: list[tuple[int, _Write, Any, str | None]] = []
                for item in group:
                    index, write, _, _ = item
                    try:
                        principal = self._principal(token, scope)
                        require_nodes(session, principal, {"node": write.node})
                    except LomError as exc:
                        out.append((index, _problem(exc, write.topic)))
                        continue
                    kept.append(item)
                if not kept:
                    continue
                now = max(utcnow(), now + timedelta(microseconds=1))  # the next batch's later
                outcome = values.ingest(
                    session,
                    [values.Value(write.node, write.name, value) for _, write, value, _ in kept],
                    actor=principal,
                    may_set=frozenset({direction}),
                    source="mqtt",
                    now=now,
                    max_future=timedelta(seconds=self.max_future_s),
                )
                for k, error in outcome.refused:
                    index, write, _, _ = kept[k]
                    out.append((index, _problem(values.lone(error), write.topic)))
                for applied in outcome.applied:
                    out.append(
                        (
                            kept[applied.index][0],
                            {
                                "ok": True,
                                "value": applied.value,
                                "etag": outcome.etags[applied.node],
                                "delivered_to": [
                                    {"node": n, "nv": v} for n, v in applied.delivered_to
                                ],
                            },
                        )
                    )
        return out

    def _principal(self, token: str | None, scope: Scope) -> Principal:
        if token is None:
            raise Unauthenticated(f"this needs a token with the {scope.value!r} scope")
        principal: Principal = self.tokens.check(token)
        demand(principal, scope)
        return principal


def _batches(
    parsed: list[tuple[int, _Write, Any, str | None]],
) -> Iterator[tuple[tuple[str | None, str], list[tuple[int, _Write, Any, str | None]]]]:
    """``parsed`` cut into runs of one token and verb, none setting a variable twice."""
    batch: list[tuple[int, _Write, Any, str | None]] = []
    key: tuple[str | None, str] | None = None
    variables: set[tuple[str, str]] = set()
    for item in parsed:
        _, write, _, token = item
        variable = (write.node, write.name)
        if batch and ((token, write.verb) != key or variable in variables):
            assert key is not None
            yield key, batch
            batch, variables = [], set()
        key = (token, write.verb)
        batch.append(item)
        variables.add(variable)
    if batch:
        assert key is not None
        yield key, batch


@dataclass(frozen=True, slots=True)
class _Write:
    """One ``.../set`` or ``.../report`` message, as it came."""

    node: str
    name: str
    payload: bytes
    token: str | None
    """Given as the MQTT 5 user property (the payload may carry one instead)."""
    topic: str
    verb: str


def _problem(error: LomError, topic: str) -> dict[str, Any]:
    issues = list(error.issues)
    return problem_body(
        status_for(error), error.message, kind=type(error), issues=issues, instance=topic
    )


_VERBS: dict[str, tuple[Scope, Direction]] = {
    "set": (Scope.write, "in"),
    "report": (Scope.report, "out"),
}
"""What each inbound topic does: set an input (``write``), or report an output (``report``)."""


async def _publish_all(
    client: aiomqtt.Client, messages: list[tuple[str, dict[str, Any], bool]]
) -> None:
    """Publish ``messages`` (at QoS 0) in order, returning once the last is written.

    aiomqtt awaits each publish on its own, a future and a wake-up a message, which cost
    more than the message.  All but the last are handed to its paho client (which
    queues them, in order, for the socket); the last goes through aiomqtt and is
    awaited, and once it is written every one before it is."""
    paho = client._client  # aiomqtt's own paho client: QoS 0 asks nothing back
    *first, (topic, payload, retain) = messages
    for each_topic, each_payload, each_retain in first:
        info = paho.publish(each_topic, orjson.dumps(each_payload), qos=0, retain=each_retain)
        if info.rc != mqtt.MQTT_ERR_SUCCESS:
            raise aiomqtt.MqttCodeError(info.rc, "Could not publish message")
    await client.publish(topic, orjson.dumps(payload), qos=0, retain=retain)


def _wanted(entry: Entry) -> bool:
    return entry.kind in ("nv", "lom") or (entry.kind == "pose" and entry.topic[:4] == "run/")


def _user_token(properties: Properties | None) -> str | None:
    for key, value in getattr(properties, "UserProperty", None) or ():
        if key.lower() == "authorization":
            scheme, _, token = str(value).partition(" ")
            return token.strip() if scheme.lower() == "bearer" else str(value).strip()
    return None


def _parsed(payload: bytes, token: str | None) -> tuple[Any, str | None]:
    try:
        body = orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        raise Malformed(f"the payload is not JSON: {exc}") from None
    if isinstance(body, dict) and "value" in body and set(body) <= {"value", "token"}:
        given = body.get("token")
        return body["value"], token or (given if isinstance(given, str) else None)
    return body, token
