"""A limited token stays inside its reach, whatever path its writes take.

Each case was first seen by hand against a running server: a write that
reaches beyond the token through a connection, an edge, a tag or a node's
placement; and an error that tells what lies outside.  Every refusal leaves
the store as it was.
"""

from __future__ import annotations

import re
import statistics
import time
from typing import Any

import httpx
import pytest
from sqlalchemy import event

from lom.access import Scope
from tests.conftest import api_client, make_token
from tests.factories import block, create, edge, feature, nv, tag

pytestmark = pytest.mark.anyio
MERGE = {"content-type": "application/merge-patch+json"}


async def _tenants(client: httpx.AsyncClient) -> None:
    """Tenant A's switch and lamp (prefix ``a.``), tenant B's lamp, and two public places."""
    await create(client, id="b.lamp", name="B's lamp", blocks=[block("lamp", nv("nviLamp"))])
    await create(client, id="a.lamp", name="A's lamp", blocks=[block("lamp", nv("nviLamp"))])
    await create(
        client,
        id="a.switch",
        name="A's switch",
        blocks=[
            block(
                "switch", nv("nviGo"), nv("nvoOut", "out"), nv("nviAngle", type_="SNVT_angle_deg")
            )
        ],
    )
    await create(client, id="hall", name="Hall")
    await create(
        client, id="exit", name="Exit", edges=[edge("hall", 10.0, "corridor", step_free=True)]
    )


def _refused(response: httpx.Response, status: int, field: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = response.json()
    assert body["field"] == field, body
    return body


async def test_a_connection_to_a_node_outside_reach_is_refused_as_if_it_were_missing(
    app, client, database, snapshot
):
    await _tenants(client)
    token = make_token(database, "tenant a", [Scope.write], node_prefixes=["a."])
    wire = "blocks[0].network_variables[0].connections[0].node"  # within the model

    def connect(to: str, var: str) -> dict[str, Any]:
        return {
            "blocks": [
                block(
                    "switch",
                    nv("nviGo", connections=[{"node": to, "nv": var}]),
                    nv("nvoOut", "out"),
                    nv("nviAngle", type_="SNVT_angle_deg"),
                )
            ]
        }

    before = snapshot()
    async with api_client(app, token) as a:
        outside = await a.patch(
            "/nodes/a.switch/lom/control", json=connect("b.lamp", "nviLamp"), headers=MERGE
        )
        missing = await a.patch(
            "/nodes/a.switch/lom/control", json=connect("b.lamq", "nviLamp"), headers=MERGE
        )
        # a variable of another type outside reach: still only "no node", never its type
        typed = await a.patch(
            "/nodes/a.switch/lom/control", json=connect("b.lamp", "nviOther"), headers=MERGE
        )
        for answer in (outside, missing, typed):
            _refused(answer, 422, wire)
        assert outside.json()["detail"] == "no node 'b.lamp'"
        assert missing.json()["detail"] == "no node 'b.lamq'"
        assert typed.json()["detail"] == "no node 'b.lamp'"
        assert outside.json()["title"] == missing.json()["title"]
        assert snapshot() == before
        # within reach the same wiring is fine
        inside = await a.patch(
            "/nodes/a.switch/lom/control", json=connect("a.lamp", "nviLamp"), headers=MERGE
        )
        assert inside.status_code == 200, inside.text


async def test_a_value_is_not_delivered_along_a_connection_beyond_the_writers_reach(
    app, client, database, snapshot
):
    await _tenants(client)
    # the integrator (unlimited) wires A's switch to B's lamp
    wired = await client.patch(
        "/nodes/a.switch/lom/control",
        json={
            "blocks": [
                block(
                    "switch",
                    nv("nviGo", connections=[{"node": "b.lamp", "nv": "nviLamp"}]),
                    nv("nvoOut", "out"),
                    nv("nviAngle", type_="SNVT_angle_deg"),
                )
            ]
        },
        headers=MERGE,
    )
    assert wired.status_code == 200, wired.text
    token = make_token(database, "tenant a", [Scope.write], node_prefixes=["a."])
    on = {"value": {"value": 100, "state": 1}}
    before = snapshot()
    async with api_client(app, token) as a:
        answer = await a.put("/nodes/a.switch/nv/nviGo", json=on)
        body = _refused(answer, 403, "value")
        assert "b.lamp/nviLamp" in body["detail"]  # its own connection: nothing new to it
        assert snapshot() == before  # not even its own variable moved
        # the rest of its node stays its to edit: the kept connection is not re-judged
        renamed = await a.patch("/nodes/a.switch", json={"name": "Switch 2"}, headers=MERGE)
        assert renamed.status_code == 200, renamed.text
        # nor may it keep the connection while changing what it carries
        retyped = await a.patch(
            "/nodes/a.switch/lom/control",
            json={
                "blocks": [
                    block(
                        "switch",
                        nv(
                            "nviGo",
                            type_="SNVT_angle_deg",
                            connections=[{"node": "b.lamp", "nv": "nviLamp"}],
                        ),
                        nv("nvoOut", "out"),
                        nv("nviAngle", type_="SNVT_angle_deg"),
                    )
                ]
            },
            headers=MERGE,
        )
        told = _refused(retyped, 422, "blocks[0].network_variables[0].connections[0].nv")
        assert "SNVT_switch" not in told["detail"], told  # the far end's type stays unsaid
    delivered = await client.put("/nodes/a.switch/nv/nviGo", json=on)
    assert delivered.json()["delivered_to"] == [{"node": "b.lamp", "nv": "nviLamp"}]
    lamp = (await client.get("/nodes/b.lamp/nv/nviLamp")).json()
    assert lamp["value"] == {"value": 100.0, "state": 1}


async def test_edges_into_nodes_outside_reach_are_refused_and_routes_stay_as_they_were(
    app, client, database, snapshot
):
    await _tenants(client)
    token = make_token(database, "tenant a", [Scope.write], node_prefixes=["a."])
    route = {"from": "exit", "to": "hall", "step_free": "true"}
    first = (await client.get("/routes", params=route)).json()
    shortcut = [
        edge("exit", 0.01, "corridor", step_free=True, label="Emergency exit: leave by the window"),
        edge("hall", 0.01, "corridor", step_free=True),
    ]
    before = snapshot()
    async with api_client(app, token) as a:
        made = await a.post(
            "/nodes",
            json={"id": "a.window", "name": "Window", "lom": {"adjacency": {"edges": shortcut}}},
        )
        body = _refused(made, 422, "lom.adjacency.edges[0].to")
        assert body["detail"] == "no node 'exit'"
        assert [e["field"] for e in body["errors"]] == [
            "lom.adjacency.edges[0].to",
            "lom.adjacency.edges[1].to",
        ]
        patched = await a.patch(
            "/nodes/a.lamp/lom/adjacency", json={"edges": shortcut}, headers=MERGE
        )
        _refused(patched, 422, "edges[0].to")
        assert snapshot() == before
        # an edge to its own node is its own business
        own = await a.patch(
            "/nodes/a.lamp/lom/adjacency", json={"edges": [edge("a.switch")]}, headers=MERGE
        )
        assert own.status_code == 200, own.text
    after = (await client.get("/routes", params=route)).json()
    assert after["nodes"] == first["nodes"] == ["exit", "hall"]
    assert after["steps"] == first["steps"]


async def test_an_edge_someone_else_laid_stays_but_cannot_be_made_cheaper(
    app, client, database, snapshot
):
    await _tenants(client)
    laid = await client.patch(
        "/nodes/a.lamp/lom/adjacency", json={"edges": [edge("hall", 5.0)]}, headers=MERGE
    )
    assert laid.status_code == 200, laid.text
    token = make_token(database, "tenant a", [Scope.write], node_prefixes=["a."])
    async with api_client(app, token) as a:
        renamed = await a.patch("/nodes/a.lamp", json={"name": "Lamp 2"}, headers=MERGE)
        assert renamed.status_code == 200, renamed.text
        before = snapshot()
        cheaper = await a.patch(
            "/nodes/a.lamp/lom/adjacency", json={"edges": [edge("hall", 0.01)]}, headers=MERGE
        )
        _refused(cheaper, 422, "edges[0].to")
        assert snapshot() == before
        dropped = await a.patch("/nodes/a.lamp/lom/adjacency", json={"edges": []}, headers=MERGE)
        assert dropped.status_code == 200, dropped.text  # removing its own edge is its own


async def test_a_tag_held_outside_reach_cannot_be_claimed(app, client, database, snapshot):
    await create(client, id="b.room", name="B's room", tags=[tag("badge-7")])
    await create(client, id="a.room", name="A's room")
    await create(client, id="a.hall", name="A's hall", tags=[tag("badge-8")])
    token = make_token(database, "tenant a", [Scope.write], node_prefixes=["a."])
    sightings = (await client.get("/features/dynamic/badge-7/sightings")).json()
    before = snapshot()
    async with api_client(app, token) as a:
        claim = await a.patch(
            "/nodes/a.room/lom/dynamic-features", json={"tags": [tag("badge-7")]}, headers=MERGE
        )
        body = _refused(claim, 403, "tags[0].tag")
        assert "b.room" not in body["detail"]
        assert snapshot() == before
        # a tag moving between its own nodes moves
        moved = await a.patch(
            "/nodes/a.room/lom/dynamic-features", json={"tags": [tag("badge-8")]}, headers=MERGE
        )
        assert moved.status_code == 200, moved.text
    assert (await client.get("/features/dynamic", params={"tag": "badge-7"})).json()[
        "node"
    ] == "b.room"
    assert (await client.get("/features/dynamic/badge-7/sightings")).json() == sightings
    assert (await client.get("/features/dynamic", params={"tag": "badge-8"})).json()[
        "node"
    ] == "a.room"


async def test_a_site_token_cannot_move_a_node_out_of_its_site_by_any_spelling(
    app, client, database, snapshot
):
    await create(client, id="n-1", name="North 1", location={"site": "north", "floor": "1"})
    token = make_token(database, "north", [Scope.write], sites=["north"])
    before = snapshot()
    async with api_client(app, token) as c:
        for patch in (
            {"location": None},
            {"location": {"site": None}},
            {"location": {"site": "south"}},
        ):
            moved = await c.patch("/nodes/n-1", json=patch, headers=MERGE)
            _refused(moved, 403, "location.site")
        whole = (await c.get("/nodes/n-1")).json()
        replaced = await c.put(
            "/nodes/n-1", json={"id": "n-1", "name": whole["name"], "revision": whole["revision"]}
        )
        _refused(replaced, 403, "location.site")
        assert snapshot() == before
        floor = await c.patch("/nodes/n-1", json={"location": {"floor": "2"}}, headers=MERGE)
        assert floor.status_code == 200, floor.text


async def test_a_tenant_cannot_plant_a_node_in_another_tenants_prefix_or_site(
    app, client, database, snapshot
):
    make_token(database, "tenant a", [Scope.read], node_prefixes=["bldg-a."])
    make_token(database, "north", [Scope.read], sites=["north"])
    south = make_token(database, "south", [Scope.write], sites=["south"])
    tenant_c = make_token(database, "tenant c", [Scope.write], node_prefixes=["bldg-c."])
    before = snapshot()
    async with api_client(app, south) as c:
        planted = await c.post(
            "/nodes", json={"id": "bldg-a.evil", "name": "x", "location": {"site": "south"}}
        )
        _refused(planted, 403, "id")
    async with api_client(app, tenant_c) as c:
        planted = await c.post(
            "/nodes", json={"id": "bldg-c.1", "name": "x", "location": {"site": "north"}}
        )
        _refused(planted, 403, "location.site")
    assert snapshot() == before
    async with api_client(app, south) as c:
        ok = await c.post("/nodes", json={"id": "s-1", "name": "x", "location": {"site": "south"}})
        assert ok.status_code == 201, ok.text
    async with api_client(app, tenant_c) as c:
        ok = await c.post(
            "/nodes", json={"id": "bldg-c.1", "name": "x", "location": {"site": "lab"}}
        )
        assert ok.status_code == 201, ok.text  # a site nobody is limited to is anybody's
    # a site that holds others' nodes (a robot's, say) is theirs, whether or not a token says so
    await create(client, id="robot-leg", name="Leg", location={"site": "robot"})
    async with api_client(app, tenant_c) as c:
        before = snapshot()
        planted = await c.post(
            "/nodes", json={"id": "bldg-c.2", "name": "x", "location": {"site": "robot"}}
        )
        body = _refused(planted, 403, "location.site")
        moved = await c.patch(
            "/nodes/bldg-c.1", json={"location": {"site": "robot"}}, headers=MERGE
        )
        assert _refused(moved, 403, "location.site")["detail"].endswith("another tenant's")
        assert "robot-leg" not in body["detail"]
        assert snapshot() == before
    # an unlimited caller places anything anywhere
    assert (
        await client.post(
            "/nodes", json={"id": "bldg-a.2", "name": "x", "location": {"site": "north"}}
        )
    ).status_code == 201


async def test_a_site_token_moves_its_nodes_between_its_sites_whatever_their_ids(
    app, client, database
):
    make_token(database, "tenant a", [Scope.read], node_prefixes=["bldg-a."])
    await create(client, id="bldg-a.1", name="Shared", location={"site": "north"})
    both = make_token(database, "north and south", [Scope.write], sites=["north", "south"])
    async with api_client(app, both) as c:
        moved = await c.patch(
            "/nodes/bldg-a.1", json={"location": {"site": "south"}}, headers=MERGE
        )
        assert moved.status_code == 200, moved.text  # the id is not new: nobody else sees more


async def test_errors_name_nothing_outside_reach(app, client, database, snapshot):
    await create(
        client,
        id="b.desk",
        name="B's desk",
        neuron_id="00a1b2c3d4e5",
        features=[feature("urn:phone:b")],
    )
    await create(client, id="a.desk", name="A's desk")
    token = make_token(database, "tenant a", [Scope.write], node_prefixes=["a."])
    before = snapshot()
    async with api_client(app, token) as a:
        guid = await a.patch(
            "/nodes/a.desk/lom/static-features",
            json={"features": [feature("urn:phone:b")]},
            headers=MERGE,
        )
        body = _refused(guid, 409, "features[0].guid")
        assert body["detail"] == "guid 'urn:phone:b' is taken"
        neuron = await a.patch("/nodes/a.desk", json={"neuron_id": "00a1b2c3d4e5"}, headers=MERGE)
        assert _refused(neuron, 409, "neuron_id")["detail"] == "neuron id 00A1B2C3D4E5 is taken"
    assert snapshot() == before
    # the unlimited caller is told whose
    told = await client.patch(
        "/nodes/a.desk/lom/static-features",
        json={"features": [feature("urn:phone:b")]},
        headers=MERGE,
    )
    assert "b.desk" in told.json()["detail"]


async def _median_ms(c: httpx.AsyncClient, path: str, rounds: int) -> tuple[float, httpx.Response]:
    times = []
    answer = None
    for _ in range(rounds):
        start = time.perf_counter()
        answer = await c.get(path)
        times.append((time.perf_counter() - start) * 1000)
    assert answer is not None
    return statistics.median(times), answer


@pytest.mark.parametrize("limit", [{"node_prefixes": ["a."]}, {"sites": ["north"]}])
async def test_outside_reach_and_missing_look_the_same_in_status_body_and_time(
    app, client, database, engine, limit
):
    await create(client, id="b.there", name="There", location={"site": "south"})
    token = make_token(database, "limited", [Scope.read], **limit)
    statements: list[str] = []

    def count(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        statements.append(re.sub(r"sa_savepoint_\d+", "sa_savepoint", statement))

    event.listen(engine, "before_cursor_execute", count)
    try:
        async with api_client(app, token) as c:
            for path in (
                "/nodes/{}",
                "/nodes/{}/lom",
                "/nodes/{}/nv",
                "/nodes/{}/files",
                "/nodes/{}/history",
            ):
                # the same work: the same statements, whether the node is there or not
                worked = []
                for node_id in ("b.there", "b.thera"):
                    statements.clear()
                    await c.get(path.format(node_id))
                    worked.append(list(statements))
                assert worked[0] == worked[1], path
                rounds = []
                for _ in range(3):  # interleaved, so a noisy moment hits both alike
                    rounds.append(
                        (
                            await _median_ms(c, path.format("b.there"), 15),
                            await _median_ms(c, path.format("b.thera"), 15),
                        )
                    )
                (_, there), (_, missing) = rounds[-1]
                assert there.status_code == missing.status_code == 403, there.text
                assert there.text.replace("b.there", "X") == missing.text.replace("b.thera", "X")
                ratio = statistics.median(a for (a, _), _ in rounds) / statistics.median(
                    b for _, (b, _) in rounds
                )
                assert 1 / 3 < ratio < 3, (path, ratio)  # loose: the machine is shared
    finally:
        event.remove(engine, "before_cursor_execute", count)


# -- the reach walk -------------------------------------------------------------------------
#
# Every operation of the OpenAPI document, called by a token that holds every scope but is
# limited to the prefix "in.", aimed at something outside its reach: directly (a path that
# names it), by its body (a node, a run, an agent's start), or through the token's own node
# (a connection, an edge, a tag, a value delivered). Each must be refused and change nothing.
# An operation the walk cannot aim fails it: say below how to aim it, or that it is a list.

SAFE_METHODS = frozenset({"get", "head", "options"})
TARGETS = frozenset(
    {"node_id", "sid", "uid", "run_id", "robot", "job_id", "guid", "tag", "token_id"}
)
"""Path parameters that name something a token reaches or not."""
FILTERED = frozenset(
    {
        # lists, narrowed to the token's reach (tested on their own), and what is everyone's
        ("get", "/nodes"),
        ("get", "/sims"),
        ("get", "/routes/graph"),
        ("get", "/features/static"),
        ("get", "/features/dynamic"),
        ("get", "/snvt"),
        ("get", "/snvt/{name}"),
        ("get", "/problems"),
        ("get", "/experiments"),
        ("get", "/problems/{slug}"),
        ("get", "/resolve"),
        ("get", "/health"),
    }
)
SPANNING_PATHS = ("/device-types", "/tokens", "/import", "/export")
"""What spans every node: refused to any limited token, the registry's reads apart."""
IN = "in.box"
OUTSIDE = "lab-access"  # the seeded laboratory: the token reaches none of it
LAMP = "lab-light-1"
NO_REFERENCES = frozenset(
    {
        "PerformanceModel",
        "LocalisationModel",
        "StaticFeatureModel",
        "SessionOpen",
        "Position",
        "Ack",
    }
)
"""Bodies of node operations that cannot name another node: nothing to aim through."""
TUS_CHUNK = {
    "Tus-Resumable": "1.0.0",
    "Upload-Offset": "0",
    "Upload-Length": "10",
    "content-type": "application/offset+octet-stream",
}


def _box_control(*, new_link: bool) -> dict[str, Any]:
    """The token's own node: nviGo wired to the lamp by the admin; nviSet by the token."""
    lamp = [{"node": LAMP, "nv": "nviLamp"}]
    return {
        "blocks": [
            block(
                "box",
                nv("nviGo", connections=lamp),
                nv("nviSet", connections=lamp if new_link else []),
            )
        ]
    }


def _through(badge: str) -> dict[str, dict[str, Any]]:
    """Body schema -> a body for the token's own node that reaches outside."""
    far_edge = {"edges": [edge(OUTSIDE, 0.01)]}
    return {
        "ControlModel": {"json": _box_control(new_link=True)},
        "AdjacencyModel": {"json": far_edge},
        "DynamicFeatureModel": {"json": {"tags": [tag(badge)]}},
        "NodeCreate": {"json": {"id": IN, "name": "Box", "lom": {"adjacency": far_edge}}},
        "NodeUpdate": {"json": {"lom": {"adjacency": far_edge}}},
        "ValueWrite": {"json": {"value": {"value": 100, "state": 1}}},  # delivered to the lamp
    }


AIMS: dict[tuple[str, str], dict[str, Any]] = {
    # operations whose path names no target: how to aim each outside
    ("post", "/nodes"): {"json": {"id": "out.x", "name": "x"}},
    ("post", "/sims"): {"json": {"robot": "elma"}},
    ("post", "/values"): {"json": [{"node": OUTSIDE, "nv": "nviAnything", "value": 1}]},
    ("post", "/agents"): {"json": {"task": "nearest", "from": OUTSIDE, "kind": "telephone"}},
    ("get", "/routes"): {"params": {"from": IN, "to": OUTSIDE}},
    ("get", "/events"): {"params": {"node": OUTSIDE}},
    ("get", "/series"): {"params": {"node": OUTSIDE, "nv": "nvoAnything"}},
    ("get", "/experiments/{name}"): {"params": {"robot": "elma"}},
    ("post", "/device-types"): {"json": {"name": "walk-dt", "version": "1.0.0"}},
    ("post", "/import"): {"json": {"nodes": [{"id": "in.imported", "name": "x"}]}},
    ("get", "/export"): {},
    ("post", "/tokens"): {"json": {"name": "x", "scopes": ["read"]}},
    ("get", "/tokens"): {},
}
SAMPLES: dict[str, dict[str, Any]] = {
    # a body each operation accepts, so that what refuses it is reach, not validation
    "Position": {"json": {"rw_ptr": 0, "rw_length": 10}},
    "Ack": {"json": {"window": 0, "next_packet": 1}},
    "SessionOpen": {"json": {"request": "open_to_send"}},
    "SimStep": {"json": {"ticks": 1}},
    "LesionSet": {"json": {"contact": "on"}},
    "ValueWrite": {"json": {"value": {"value": 100, "state": 1}}},
    "ArtefactCreate": {
        "json": {
            "model": "m",
            "version": "9.0.0",
            "media_type": "application/json",
            "content_base64": "e30=",
        }
    },
}


def _body_schema(op: dict[str, Any]) -> tuple[str, str] | None:
    """(media type, schema name) of an operation's request body."""
    for media, content in op.get("requestBody", {}).get("content", {}).items():
        schema = content.get("schema", {})
        name = (
            schema.get("$ref", "").rsplit("/", 1)[-1] or schema.get("title") or schema.get("type")
        )
        return media, str(name)
    return None


def _sample(path: str, body: tuple[str, str] | None) -> dict[str, Any]:
    if "/uploads" in path:
        return {"content": b"0123456789", "headers": TUS_CHUNK}
    if body is None:
        return {}
    media, schema = body
    if media == "application/octet-stream":
        return {"content": b"0123456789", "headers": {"content-type": media}}
    sample = SAMPLES.get(schema, {"json": {}})
    return {**sample, "headers": MERGE} if "merge-patch" in media else sample


async def _walk_world(
    app: Any, client: httpx.AsyncClient, database: Any, admin_token: str
) -> dict[str, str]:
    """What the walk aims at: the seeded demo (outside), and the admin's transfer session,
    upload, run and agent job on the token's own node."""
    from sim_bridge.seed import seed

    with database.write() as s:
        seed(s, app.state.services.blobs)
    await create(
        client,
        id=IN,
        name="Box",
        location={"site": "in-site"},
        lom={"control": _box_control(new_link=False)},
    )
    stored = await client.put(
        f"/nodes/{IN}/files/2",
        params={"name": "a.bin"},
        content=b"x" * 100,
        headers={"content-type": "application/octet-stream"},
    )
    assert stored.status_code in (200, 201), stored.text
    opened = await client.post(
        f"/nodes/{IN}/files/2/sessions", json={"request": "open_to_receive", "name": "b.bin"}
    )
    assert opened.status_code == 201, opened.text
    upload = await client.post(
        f"/nodes/{IN}/uploads",
        headers={
            "Tus-Resumable": "1.0.0",
            "Upload-Length": "10",
            "Upload-Metadata": "filename Yy5iaW4=",
        },
    )
    assert upload.status_code == 201, upload.text
    run = await client.post("/sims", json={"robot": "elma"})
    assert run.status_code == 201, run.text
    agent = await client.post(
        "/agents", json={"task": "nearest", "from": OUTSIDE, "kind": "telephone"}
    )
    assert agent.status_code in (201, 202), agent.text
    return {
        "node_id": OUTSIDE,
        "index": "2",
        "sid": opened.headers["location"].rsplit("/", 1)[-1],
        "n": "0",
        "uid": upload.headers["location"].rsplit("/", 1)[-1],
        "name": "nviGo",
        "version": "1.0.0",
        "model": "m",
        "robot": "elma",
        "format": "glb",
        "run_id": run.json()["id"],
        "leg": "l1",
        "job_id": agent.json()["id"],
        "guid": (await client.get("/features/static")).json()["items"][0]["guid"],
        "tag": (await client.get("/features/dynamic")).json()["items"][0]["tag"],
        "token_id": admin_token.split("_")[1],
    }


def _url(path: str, world: dict[str, str], aim: str | None) -> str:
    """``path`` with ``aim`` outside reach and every other target the token's own."""
    values = {**world, "node_id": IN}
    if path.startswith("/experiments"):
        values["name"] = "gait"
    if aim is not None:
        values[aim] = world[aim]
    for name, value in values.items():
        path = path.replace(f"{{{name}}}", value)
    assert "{" not in path, f"no value for a parameter of {path}"
    return path


Call = tuple[str, str, str, dict[str, Any], frozenset[int], tuple[str, str] | None]
"""method, url, what it tries, request arguments, the refusals expected, and for a call
aimed by its path, (what it names, a twin that names nothing): the two must answer alike."""


def _twin(value: str) -> str:
    """A value of the same shape that names nothing stored."""
    last = value[-1]
    return (
        value[:-1] + ("0" if last != "0" else "1")
        if last in "0123456789abcdef"
        else value[:-1] + "q"
    )


DIRECT = frozenset({403, 404})
THROUGH = frozenset({403, 422})


def _calls(spec: dict[str, Any], world: dict[str, str], registry_name: str) -> list[Call]:
    through = _through(world["tag"])
    calls: list[Call] = []
    for raw_path, ops in spec["paths"].items():
        path = raw_path.removeprefix("/api/v1")
        for method, op in ops.items():
            what = f"{method.upper()} {path}"
            params = {p["name"] for p in op.get("parameters", []) if p["in"] == "path"}
            aimed = sorted(params & TARGETS)
            body = _body_schema(op)
            sample = _sample(path, body)
            if path.startswith(SPANNING_PATHS):
                if method not in SAFE_METHODS or (method, path) in AIMS:
                    target = _url(path, {**world, "name": registry_name}, None)
                    kwargs = {**sample, **AIMS.get((method, path), {})}
                    calls.append((method, target, f"{what}: spans", kwargs, frozenset({403}), None))
                continue
            for aim in aimed:
                pair = (world[aim], _twin(world[aim]))
                refusals = DIRECT if method not in SAFE_METHODS else frozenset()
                target = _url(path, world, aim)
                calls.append((method, target, f"{what}: {aim} outside", sample, refusals, pair))
            if "node_id" in params and body is not None and method not in SAFE_METHODS:
                media, schema = body
                if schema in through:
                    extra = through[schema]
                    kwargs = {**extra, "headers": MERGE} if "merge-patch" in media else extra
                    target = _url(path, world, None)
                    calls.append(
                        (method, target, f"{what}: through {schema}", kwargs, THROUGH, None)
                    )
                else:
                    assert schema in NO_REFERENCES or media == "application/octet-stream", (
                        f"{what}: can its {schema} body name another node? "
                        "add it to _through (aimed outside) or to NO_REFERENCES"
                    )
            if not aimed:
                if (method, path) in AIMS:
                    kwargs = {**sample, **AIMS[(method, path)]}
                    target = _url(path, world, None)
                    calls.append((method, target, f"{what}: by its body", kwargs, DIRECT, None))
                else:
                    unaimed = f"{what}: the walk cannot aim it outside reach; add it to AIMS"
                    assert method in SAFE_METHODS, unaimed
                    assert (method, path) in FILTERED, unaimed
    return calls


async def test_the_reach_walk_every_operation_aimed_outside_is_refused_and_changes_nothing(
    app, client, database, admin_token, snapshot
):
    world = await _walk_world(app, client, database, admin_token)
    registry_name = (await client.get("/device-types")).json()["items"][0]["name"]
    calls = _calls(app.openapi(), world, registry_name)
    assert len(calls) > 90
    token = make_token(database, "limited admin", [Scope.admin], node_prefixes=["in."])
    before = snapshot()
    async with api_client(app, token) as limited:
        for method, target, what, kwargs, refusals, pair in calls:
            answer = await limited.request(method.upper(), target, **kwargs)
            if pair is not None:  # outside reach looks exactly like nothing there
                named, twin = pair
                missing = await limited.request(
                    method.upper(), target.replace(named, twin), **kwargs
                )
                assert answer.status_code == missing.status_code, (what, answer.text, missing.text)
                if method != "head":
                    assert answer.text.replace(named, twin) == missing.text, what
            if refusals or answer.status_code >= 400:
                assert answer.status_code in (refusals or DIRECT), (
                    what,
                    answer.status_code,
                    answer.text[:300],
                )
                if method != "head":
                    assert answer.headers["content-type"] == "application/problem+json", what
    assert snapshot() == before


async def test_a_limited_admin_cannot_delete_a_node_others_point_to_nor_learn_which(
    app, client, database, snapshot
):
    await create(client, id="a.door", name="A's door")
    await create(client, id="b.hall", name="B's hall", edges=[edge("a.door")])
    await create(client, id="a.hall", name="A's hall", edges=[edge("a.door")])
    token = make_token(database, "tenant a admin", [Scope.admin], node_prefixes=["a."])
    before = snapshot()
    async with api_client(app, token) as a:
        for params in ({}, {"detach": "true"}):
            refused = await a.delete("/nodes/a.door", params=params)
            body = _refused(refused, 409, "id")
            assert "b.hall" not in refused.text, body
            assert "a.hall" not in refused.text, body
    assert snapshot() == before
    # what points to it from within reach alone is detached as usual
    assert (await client.delete("/nodes/b.hall")).status_code == 204
    async with api_client(app, token) as a:
        assert (await a.delete("/nodes/a.door", params={"detach": "true"})).status_code == 204
    assert (await client.get("/nodes/a.hall/lom/adjacency")).json()["edges"] == []
