"""GET /events: what it refuses (its good path runs through real servers in tests/e2e)."""

import pytest

from lom.access import Scope
from tests.conftest import api_client, make_token, socket_close_code
from tests.factories import node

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
