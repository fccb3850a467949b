"""GET /events: what it refuses, and what a limited token hears on it (its good path runs
through real servers in tests/e2e)."""

import asyncio
import json
from collections.abc import Callable
from typing import Any

import pytest

from lom.access import Scope
from sim_bridge.seed import seed
from storage import events
from tests.conftest import api_client, make_token, socket_answer, socket_close_code
from tests.factories import block, create, node, nv

pytestmark = pytest.mark.anyio


@pytest.mark.parametrize(
    ("params", "headers", "field"),
    [
        ({}, {}, "node"),
        ({"node": "Not A Node"}, {}, "node"),
        ({"node": [f"n{i}" for i in range(101)]}, {}, "node"),
        ({"node": "a"}, {"Last-Event-ID": "yesterday"}, "last_event_id"),
        ({"node": "a", "last_event_id": "-1"}, {}, "last_event_id"),
    ],
)
async def test_a_bad_follow_is_a_problem_naming_the_field(client, params, headers, field):
    r = await client.get("/events", params=params, headers=headers)
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/problem+json"
    assert field in r.text


async def test_a_limited_token_may_follow_only_its_nodes(app, client, database):
    assert (await client.post("/nodes", json=node("hall-1"))).status_code == 201
    token = make_token(database, "lab only", [Scope.read], node_prefixes=["lab-"])
    async with api_client(app, token) as limited:
        r = await limited.get("/events", params={"node": "hall-1"})
    assert r.status_code == 403
    assert "node" in r.text


@pytest.mark.parametrize("query", ["", "node=Not%20A%20Node", "node=a&last_event_id=yesterday"])
async def test_a_bad_follow_over_a_websocket_is_closed_with_4422(app, query):
    assert await socket_close_code(app, "/api/v1/events/ws", query) == 4422


@pytest.mark.parametrize("reads_need_token", [False, True])
async def test_a_limited_token_follows_only_its_nodes_over_a_websocket_too(
    app_with, database, admin_token, reads_need_token
):
    app = app_with(reads_need_token=reads_need_token)
    async with api_client(app, admin_token) as admin:
        for body in (node("hall-1"), node("lab-1"), node("shed-1", location={"site": "yard"})):
            assert (await admin.post("/nodes", json=body)).status_code == 201
    by_prefix = make_token(database, "lab only", [Scope.read], node_prefixes=["lab-"])
    by_site = make_token(database, "yard only", [Scope.read], sites=["yard"])
    for token, outside, inside in ((by_prefix, "hall-1", "lab-1"), (by_site, "lab-1", "shed-1")):
        query = f"node={inside}&node={outside}"
        sent = await socket_answer(app, f"/api/v1/events/ws?{query}", token)
        assert sent[0]["type"] == "websocket.close", sent
        assert sent[0]["code"] == 4403
        async with api_client(app, token) as c:
            twin = await c.get("/events", params={"node": [inside, outside]})
        assert twin.status_code == 403
        assert (
            sent[0]["reason"]
            == twin.json()["detail"]
            == f"this token may not reach node {outside!r}"
        )
        accepted = await socket_answer(app, f"/api/v1/events/ws?node={inside}", token)
        assert accepted[0]["type"] == "websocket.accept", accepted
    anonymous = await socket_answer(app, "/api/v1/events/ws?node=hall-1")
    if reads_need_token:
        assert anonymous[0]["type"] == "websocket.close"
        assert anonymous[0]["code"] == 1008  # refused by the token check, as any request
    else:
        assert anonymous[0]["type"] == "websocket.accept"


# -- a stream left open ------------------------------------------------------------------


class Follower:
    """A client of ``/api/v1/events`` (``sse``) or ``/api/v1/events/ws`` (``ws``) on ``app``,
    by raw ASGI in the background: it stays until the server ends it or it leaves."""

    def __init__(self, app: Any, transport: str, query: str, token: str | None) -> None:
        self.app, self.ws = app, transport == "ws"
        path = "/api/v1/events/ws" if self.ws else "/api/v1/events"
        headers = [(b"host", b"lom.test")]
        if token:
            headers.append((b"authorization", f"Bearer {token}".encode()))
        self.scope = {
            "type": "websocket" if self.ws else "http",
            "asgi": {"version": "3.0"},
            "http_version": "1.1",
            "method": "GET",
            "scheme": "ws" if self.ws else "http",
            "path": path,
            "raw_path": path.encode(),
            "query_string": query.encode(),
            "headers": headers,
            "server": ("lom.test", 80),
            "client": ("127.0.0.1", 1),
            "root_path": "",
            "subprotocols": [],
        }
        self.sent: list[dict[str, Any]] = []
        self.asked = False
        self.gone = asyncio.Event()
        self.task: asyncio.Task[None] | None = None

    async def receive(self) -> dict[str, Any]:
        if not self.asked:
            self.asked = True
            return {"type": "websocket.connect"} if self.ws else {"type": "http.request"}
        await self.gone.wait()
        return (
            {"type": "websocket.disconnect", "code": 1000}
            if self.ws
            else {"type": "http.disconnect"}
        )

    async def send(self, message: dict[str, Any]) -> None:
        self.sent.append(message)

    @property
    def opened(self) -> bool:
        kinds = [m["type"] for m in self.sent]
        if self.ws:
            return "websocket.accept" in kinds
        return any(m.get("status") == 200 for m in self.sent) and "http.response.body" in kinds

    @property
    def ended(self) -> bool:
        """Whether the server ended it (the client has not left)."""
        if self.ws:
            return any(m["type"] == "websocket.close" for m in self.sent)
        return any(m["type"] == "http.response.body" and not m.get("more_body") for m in self.sent)

    def events(self) -> list[dict[str, Any]]:
        """The messages sent so far, as ``{"event", "id", "data"}``."""
        if self.ws:
            return [json.loads(m["text"]) for m in self.sent if m["type"] == "websocket.send"]
        text = b"".join(m.get("body", b"") for m in self.sent if m["type"] == "http.response.body")
        out = []
        for chunk in text.decode().split("\n\n"):
            fields = dict(
                line.split(": ", 1) for line in chunk.splitlines() if not line.startswith(":")
            )
            if "event" in fields:
                out.append(
                    {
                        "event": fields["event"],
                        "id": int(fields["id"]),
                        "data": json.loads(fields["data"]),
                    }
                )
        return out

    async def until(self, condition: Callable[[], bool]) -> None:
        async with asyncio.timeout(10):
            while not condition():
                if self.task is not None and self.task.done():
                    self.task.result()  # the app failed: say how
                    assert condition()
                await asyncio.sleep(0.01)

    async def __aenter__(self) -> "Follower":
        await self.app.state.services.hub.sync()  # the stream starts now: earlier events are done
        self.task = asyncio.create_task(self.app(self.scope, self.receive, self.send))
        await self.until(lambda: self.opened or self.ended)
        assert self.opened, self.sent
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.gone.set()
        assert self.task is not None
        await asyncio.wait_for(self.task, 10)


async def heard(app: Any, follower: Follower, condition: Callable[[list[dict[str, Any]]], bool]):
    """Hand the stream what was committed, and wait until what it sent meets ``condition``."""
    await app.state.services.hub.sync()
    await follower.until(lambda: condition(follower.events()))


def kinds(sent: list[dict[str, Any]]) -> list[str]:
    """The events sent, by kind; a ``lom`` one with its model (or ``deleted``)."""
    return [
        "lom " + ("deleted" if e["data"].get("deleted") else e["data"]["model"])
        if e["event"] == "lom"
        else e["event"]
        for e in sent
    ]


LAMP = [block("lamp", nv("nviLamp"))]
ON = {"value": {"value": 100.0, "state": 1}}
MERGE = {"Content-Type": "application/merge-patch+json"}


@pytest.mark.parametrize("transport", ["sse", "ws"])
@pytest.mark.parametrize("change", ["moved", "deleted"])
async def test_a_limited_stream_ends_when_a_followed_node_may_leave_its_reach(
    app, client, database, admin_token, transport, change
):
    await create(client, id="shed-1", location={"site": "yard"}, blocks=LAMP)
    yard = make_token(database, "yard only", [Scope.read], sites=["yard"])
    async with (
        Follower(app, transport, "node=shed-1", yard) as limited,
        Follower(app, transport, "node=shed-1", admin_token) as unlimited,
    ):
        # a variable written: a value, not a model edit, so nv alone
        assert (await client.put("/nodes/shed-1/nv/nviLamp", json=ON)).status_code == 200
        told = ["nv"]
        for follower in (limited, unlimited):
            await heard(app, follower, lambda sent: kinds(sent) == told)
            assert not follower.ended
        if change == "moved":
            moved = await client.patch(
                "/nodes/shed-1", json={"location": {"site": "south"}}, headers=MERGE
            )
            assert moved.status_code == 200, moved.text
        else:
            assert (await client.delete("/nodes/shed-1")).status_code == 204
        told += ["lom node" if change == "moved" else "lom deleted"]
        for follower in (limited, unlimited):
            await heard(app, follower, lambda sent: kinds(sent) == told)
        await limited.until(lambda: limited.ended)  # that last event told, then the end
        assert limited.events() == unlimited.events()
        assert not unlimited.ended
        if change == "moved":  # the node's events flow on, to the unlimited alone
            assert (await client.put("/nodes/shed-1/nv/nviLamp", json=ON)).status_code == 200
            await heard(app, unlimited, lambda sent: kinds(sent) == [*told, "nv"])
            assert kinds(limited.events()) == told
            assert not unlimited.ended
    if change == "moved":  # the reconnection is checked again, and refused
        async with api_client(app, yard) as c:
            again = await c.get(
                "/events", params={"node": "shed-1"}, headers={"Last-Event-ID": "0"}
            )
        assert again.status_code == 403


@pytest.mark.parametrize("transport", ["sse", "ws"])
async def test_a_run_is_named_on_node_events_only_to_who_reaches_its_robot(
    app, client, database, admin_token, transport
):
    with database.write() as s:
        seed(s, app.state.services.blobs)
    made = await client.post("/sims", json={})
    assert made.status_code == 201, made.text
    run = made.json()["id"]
    leg = "elma-leg-l1"
    by_prefix = make_token(database, "elma nodes", [Scope.read], node_prefixes=["elma-"])
    at_elma = make_token(database, "elma", [Scope.read], sites=["elma"])
    followers = [
        Follower(app, transport, f"node={leg}", token)
        for token in (by_prefix, at_elma, admin_token)
    ]
    async with followers[0] as nodes_only, followers[1] as robot_too, followers[2] as everyone:
        stepped = await client.post(f"/sims/{run}/step", json={"ticks": 20})
        assert stepped.status_code == 200, stepped.text
        with database.write() as s:  # a run's value from before events named the robot
            events.emit(
                s,
                events.node_topic(leg),
                "nv",
                {"t": 99.0, "run": run, "values": {leg: {}}, "source": "sim"},
            )
        for follower in followers:
            await heard(app, follower, lambda sent: any(e["data"].get("t") == 99.0 for e in sent))
        for follower, told in ((nodes_only, False), (robot_too, True), (everyone, True)):
            sent = [e["data"] for e in follower.events() if e["event"] == "nv"]
            assert len(sent) > 1
            assert all(leg in data["values"] and "robot" not in data for data in sent)
            assert all(data["source"] == "sim" for data in sent)
            ran = ["run" in data for data in sent]
            assert ran == [told] * (len(sent) - 1) + [told and follower is everyone], sent
            assert all(data.get("run", run) == run for data in sent)
            if not told:
                assert run not in json.dumps(follower.events())
