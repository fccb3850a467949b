"""GET /routes over the seeded laboratory: exact costs, constraints, spoken steps, bad input."""

import pytest

from lom.access import Scope
from tests.conftest import api_client, make_token
from tests.factories import create, edge

pytestmark = pytest.mark.anyio
MERGE = {"Content-Type": "application/merge-patch+json"}
TO_SEMINAR = {"from": "lab-access", "to": "seminar-room"}


async def route(client, **params):
    r = await client.get("/routes", params=params)
    return r.status_code, r.json()


async def test_the_best_route_takes_the_stairs_and_says_so(client, lab):
    status, body = await route(client, **TO_SEMINAR)
    assert status == 200
    assert body["nodes"] == [
        "lab-access",
        "lab-door",
        "corridor-1",
        "stairs-1",
        "landing-2",
        "seminar-room",
    ]
    assert body["cost"] == 13.0
    assert body["hops"] == 5
    assert body["next_hop"] == "lab-door"
    assert body["steps"] == [
        "Go along the lab's main aisle to Laboratory door.",
        "Go through the laboratory door to First-floor corridor.",
        "Follow the corridor, towards the stairs to Stairs, first floor.",
        "Take the stairs up to the second floor, arriving at Second-floor landing.",
        "Go through the seminar room door to Seminar room.",
        "You have arrived at Seminar room.",
    ]
    assert [leg["kind"] for leg in body["legs"]] == [
        "opening",
        "door",
        "corridor",
        "stairs",
        "door",
    ]
    assert body["alternatives"] == []


async def test_step_free_takes_the_lift(client, lab):
    status, body = await route(client, **TO_SEMINAR, step_free="true")
    assert status == 200
    assert "lift-1" in body["nodes"]
    assert body["cost"] == 15.0
    assert (
        body["steps"][3] == "Take the lift to the second floor, arriving at Second-floor landing."
    )
    assert all(leg["step_free"] for leg in body["legs"])


async def test_walking_a_two_way_edge_backwards_uses_the_kinds_own_words(client, lab):
    status, body = await route(client, **{"from": "seminar-room", "to": "lab-office"})
    assert status == 200
    assert body["steps"][1] == "Take the stairs down to floor 1, arriving at Stairs, first floor."
    assert body["steps"][3] == "Go through the laboratory door to Laboratory door."
    assert body["cost"] == 16.0


async def test_k_best_routes_come_cheapest_first(client, lab):
    status, body = await route(client, **TO_SEMINAR, k=3)
    assert status == 200
    assert [body["cost"]] + [r["cost"] for r in body["alternatives"]] == [13.0, 15.0]
    assert body["alternatives"][0]["nodes"][3] == "lift-1"  # only two loopless routes


async def test_avoid_and_max_hops(client, lab):
    status, body = await route(client, **TO_SEMINAR, avoid="stairs")
    assert (status, body["cost"]) == (200, 15.0)
    status, body = await route(client, **TO_SEMINAR, max_hops=5)
    assert (status, body["hops"]) == (200, 5)


@pytest.mark.parametrize(
    ("params", "cut", "field"),
    [
        ({"step_free": "true", "avoid": "lift"}, ["step_free", "avoid"], "step_free"),
        ({"max_hops": 4}, ["max_hops"], "max_hops"),
        ({"avoid": "lift,stairs"}, ["avoid"], "avoid"),
    ],
)
async def test_no_route_names_the_constraint_that_cut_it_off(client, lab, params, cut, field):
    status, body = await route(client, **TO_SEMINAR, **params)
    assert status == 422
    assert body["title"] == "No route"
    assert body["cut_off_by"] == cut
    assert body["field"] == field


async def test_an_out_of_service_node_is_routed_around(client, lab):
    r = await client.patch(
        "/nodes/stairs-1",
        json={"in_service": False},
        headers={"Content-Type": "application/merge-patch+json"},
    )
    assert r.status_code == 200, r.text
    status, body = await route(client, **TO_SEMINAR)
    assert (status, body["cost"]) == (200, 15.0)
    status, body = await route(client, **TO_SEMINAR, avoid="lift")
    assert status == 422
    assert body["cut_off_by"] == ["avoid", "out_of_service"]
    assert body["out_of_service"] == ["stairs-1"]
    assert "reopening stairs-1" in body["detail"]
    status, body = await route(client, **{"from": "lab-access", "to": "stairs-1"})
    assert (status, body["field"]) == (422, "to")


async def test_an_adjacency_edit_is_seen_by_the_next_route(client, lab):
    status, before = await route(client, **TO_SEMINAR)
    assert before["cost"] == 13.0
    r = await client.get("/nodes/corridor-1/lom/adjacency")
    edges = r.json()["edges"] + [
        {"to": "seminar-room", "difficulty": 1.5, "kind": "ramp", "label": "the new ramp"}
    ]
    r = await client.put(
        "/nodes/corridor-1/lom/adjacency",
        json={"edges": edges},
        headers={"If-Match": r.headers["ETag"]},
    )
    assert r.status_code == 200, r.text
    status, after = await route(client, **TO_SEMINAR)
    assert after["nodes"] == ["lab-access", "lab-door", "corridor-1", "seminar-room"]
    assert after["cost"] == 4.5
    assert after["adjacency_revision"] > before["adjacency_revision"]
    assert after["steps"][2] == "Take the new ramp to Seminar room, up to floor 2."
    annex = {
        "id": "annex",
        "name": "Annex",
        "lom": {"adjacency": {"edges": [{"to": "corridor-1", "difficulty": 2.0}]}},
    }
    assert (await client.post("/nodes", json=annex)).status_code == 201
    status, body = await route(client, **{"from": "annex", "to": "lab-access"})
    assert (status, body["cost"]) == (200, 2.0 + 1.0 + 2.0)
    assert (await client.delete("/nodes/annex")).status_code == 204
    status, body = await route(client, **{"from": "annex", "to": "lab-access"})
    assert (status, body["field"]) == (404, "from")


@pytest.mark.parametrize(
    ("params", "status", "field"),
    [
        ({"from": "nowhere", "to": "lab-office"}, 404, "from"),
        ({"from": "lab-access", "to": "nowhere"}, 404, "to"),
        ({"from": "lab-access", "to": "lab-office", "k": 0}, 422, "k"),
        ({"from": "lab-access", "to": "lab-office", "k": 11}, 422, "k"),
        ({"from": "lab-access", "to": "lab-office", "k": -3}, 422, "k"),
        ({"from": "lab-access", "to": "lab-office", "max_hops": 0}, 422, "max_hops"),
        ({"from": "lab-access", "to": "lab-office", "avoid": "stares"}, 422, "avoid"),
        ({"from": "lab-access", "to": "lab-office", "avoid": "DROP TABLE"}, 422, "avoid"),
        ({"from": "Bad Id", "to": "lab-office"}, 422, "from"),
        ({"to": "lab-office"}, 422, "from"),
    ],
)
async def test_bad_input_is_a_clear_4xx_and_changes_nothing(
    client, lab, snapshot, params, status, field
):
    before = snapshot()
    r = await client.get("/routes", params=params)
    assert r.status_code == status
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["field"] == field
    assert snapshot() == before


async def test_the_graph_reports_its_size_and_landmarks(client, lab):
    await route(client, **TO_SEMINAR)
    body = (await client.get("/routes/graph")).json()
    assert body["nodes"] == 19
    assert body["landmarks_wanted"] == 16
    assert body["bytes"] > 0


async def test_an_empty_site_has_an_empty_graph_and_no_route(client):
    # found by the fuzzer: a graph of no nodes had no scratch arrays, and reporting it was a 500
    body = (await client.get("/routes/graph")).json()
    assert body["nodes"] == 0
    missing = await client.get("/routes", params={"from": "a", "to": "b"})
    assert missing.status_code == 404


# -- a token limited to some nodes -------------------------------------------------------
#
# Tenant t's rooms (prefix ``t.``): a to b costs 2 through a hall outside its reach, 10
# through its own middle room; its wing is joined to a only through a corridor outside.
OUTSIDE = ("o.hall", "o.corridor", "Outside hall", "Secret corridor", "the hall's door")


async def estate(client):
    await create(client, id="o.hall", name="Outside hall")
    await create(client, id="o.corridor", name="Secret corridor", location={"site": "other"})
    await create(
        client,
        id="t.a",
        name="Room A",
        edges=[edge("o.hall", 1.0, "door", label="the hall's door"), edge("o.corridor", 1.0)],
    )
    await create(client, id="t.mid", name="Middle room", edges=[edge("t.a", 5.0)])
    await create(client, id="t.b", name="Room B", edges=[edge("o.hall", 1.0), edge("t.mid", 5.0)])
    await create(client, id="t.wing", name="Wing", edges=[edge("o.corridor", 1.0)])
    await create(client, id="t.island", name="Island")


@pytest.fixture
async def tenant(app, database):
    token = make_token(database, "tenant t", [Scope.read], node_prefixes=["t."])
    async with api_client(app, token) as c:
        yield c


def names_nothing_outside(text):
    return not any(word in text for word in OUTSIDE)


async def test_a_limited_token_is_routed_only_through_nodes_it_reaches(client, tenant):
    await estate(client)
    status, full = await route(client, **{"from": "t.a", "to": "t.b"})
    assert (status, full["nodes"], full["cost"]) == (200, ["t.a", "o.hall", "t.b"], 2.0)
    assert full["limited_to_reach"] is False
    r = await tenant.get("/routes", params={"from": "t.a", "to": "t.b", "k": 3})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["nodes"], body["cost"]) == (["t.a", "t.mid", "t.b"], 10.0)
    assert body["alternatives"] == []  # the way through the hall is not there for it
    assert body["limited_to_reach"] is True
    assert names_nothing_outside(r.text)


async def test_when_the_only_way_passes_outside_a_limited_token_finds_no_route(client, tenant):
    await estate(client)
    status, full = await route(client, **{"from": "t.a", "to": "t.wing"})
    assert (status, full["nodes"]) == (200, ["t.a", "o.corridor", "t.wing"])
    walled = await tenant.get("/routes", params={"from": "t.a", "to": "t.wing"})
    alone = await tenant.get("/routes", params={"from": "t.a", "to": "t.island"})
    stepped = await tenant.get(
        "/routes", params={"from": "t.a", "to": "t.wing", "step_free": "true"}
    )
    assert walled.status_code == alone.status_code == stepped.status_code == 422
    nowhere = {k: v for k, v in alone.json().items() if k not in ("detail", "instance")}
    for answer in (walled, stepped):
        assert {k: v for k, v in answer.json().items() if k not in ("detail", "instance")} == (
            nowhere
        )
        assert answer.json()["detail"] == (
            "no route from t.a to t.wing at all: nothing connects them this way"
        )
        assert names_nothing_outside(answer.text)
    assert alone.json()["cut_off_by"] == []


async def test_a_closed_node_outside_reach_is_not_named_to_a_limited_token(client, tenant):
    await estate(client)
    r = await client.patch("/nodes/o.corridor", json={"in_service": False}, headers=MERGE)
    assert r.status_code == 200, r.text
    status, full = await route(client, **{"from": "t.a", "to": "t.wing"})
    assert (status, full["out_of_service"]) == (422, ["o.corridor"])
    r = await tenant.get("/routes", params={"from": "t.a", "to": "t.wing"})
    assert (r.status_code, r.json()["cut_off_by"]) == (422, [])
    assert names_nothing_outside(r.text)
    r = await client.patch("/nodes/t.mid", json={"in_service": False}, headers=MERGE)
    assert r.status_code == 200, r.text
    r = await tenant.get("/routes", params={"from": "t.a", "to": "t.b"})
    # a closed node within reach is still named
    assert (r.status_code, r.json()["out_of_service"]) == (422, ["t.mid"])
    assert names_nothing_outside(r.text)


async def test_a_site_token_is_routed_within_its_site_as_it_stands_now(app, client, database):
    north = {"site": "north"}
    await create(client, id="hall", name="Hall")
    await create(client, id="n-1", name="North 1", location=north, edges=[edge("hall", 1.0)])
    await create(client, id="n-2", name="North 2", location=north, edges=[edge("n-1", 4.0)])
    await create(
        client,
        id="n-3",
        name="North 3",
        location=north,
        edges=[edge("hall", 1.0), edge("n-2", 4.0)],
    )
    token = make_token(database, "north", [Scope.read], sites=["north"])
    async with api_client(app, token) as north_only:
        r = await north_only.get("/routes", params={"from": "n-1", "to": "n-3"})
        assert (r.json()["nodes"], r.json()["limited_to_reach"]) == (["n-1", "n-2", "n-3"], True)
        moved = await client.patch(
            "/nodes/n-2", json={"location": {"site": "south"}}, headers=MERGE
        )
        assert moved.status_code == 200, moved.text
        r = await north_only.get("/routes", params={"from": "n-1", "to": "n-3"})
        assert (r.status_code, r.json()["cut_off_by"]) == (422, [])  # n-2 left the site
        assert "n-2" not in r.text
        assert "hall" not in r.text.lower()


async def test_graph_statistics_for_a_limited_token_count_only_what_it_reaches(client, tenant):
    await estate(client)
    everything = (await client.get("/routes/graph")).json()
    assert (everything["nodes"], everything["limited_to_reach"]) == (7, False)
    assert everything["arcs"] == 2 * 6  # six two-way edges
    r = await tenant.get("/routes/graph")
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["nodes"], body["arcs"]) == (5, 4)  # t.a, t.mid, t.b, t.wing, t.island
    assert body["limited_to_reach"] is True
    assert body["revision"] == everything["revision"]
    assert [body[k] for k in ("landmarks", "landmarks_wanted", "stale_landmarks", "bytes")] == [
        None
    ] * 4


async def test_a_limited_token_cannot_tell_which_edge_kinds_exist_outside_its_reach(client, tenant):
    await estate(client)  # the vault's secret tunnel: a custom kind, only outside t's reach
    await create(client, id="o.vault", name="Vault", edges=[edge("o.hall", 1.0, "secret-tunnel")])
    to_b = {"from": "t.a", "to": "t.b"}
    known = await client.get("/routes", params={**to_b, "avoid": "secret-tunnel"})
    unknown = await client.get("/routes", params={**to_b, "avoid": "no-such-kind"})
    assert known.status_code == 200, known.text
    assert (unknown.status_code, unknown.json()["field"]) == (422, "avoid")
    assert unknown.json()["detail"].startswith("unknown edge kind 'no-such-kind'; known kinds:")
    assert "secret-tunnel" in unknown.json()["detail"]  # the unlimited are told every kind
    for params in (to_b, {**to_b, "max_hops": 1}):  # a route; no route (it needs two hops)
        secret, none = [
            await tenant.get("/routes", params={**params, "avoid": kind})
            for kind in ("secret-tunnel", "no-such-kind")
        ]
        assert secret.status_code == none.status_code == (422 if "max_hops" in params else 200)
        assert secret.headers["content-type"] == none.headers["content-type"]
        assert secret.text.replace("secret-tunnel", "KIND") == none.text.replace(
            "no-such-kind", "KIND"
        )
        assert names_nothing_outside(secret.text)


# ---------------------------------------------------------------------- budgets


def spying(application):
    """Each answered request's ``request.state.cost``, as the rate limiter reads it."""
    seen: list[float | None] = []

    @application.middleware("http")
    async def spy(request, call_next):
        response = await call_next(request)
        seen.append(getattr(request.state, "cost", None))
        return response

    return seen


async def test_a_route_over_its_work_budget_is_a_422_naming_the_setting(app_with, lab, database):
    application = app_with(route_max_work=10_000)
    costs = spying(application)
    token = make_token(database, "reader", [Scope.read])
    async with api_client(application, token) as c:
        cheap = await c.get("/routes", params=TO_SEMINAR)
        assert cheap.status_code == 200, cheap.text
        r = await c.get("/routes", params={**TO_SEMINAR, "k": 10})
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/problem+json"
    body = r.json()
    assert body["title"] == "Over budget"
    assert body["limit"] == "LOM_ROUTE_MAX_WORK"
    assert body["lower"] == ["k", "max_hops"]
    assert body["budget"] == 10_000
    assert "LOM_ROUTE_MAX_WORK" in body["detail"]
    assert costs[0] is not None
    assert costs[0] >= 1.0
    assert costs[1] > costs[0]  # the refused one did more work, and is charged for it


async def test_a_route_out_of_time_is_a_503_naming_the_setting(app_with, lab, database):
    application = app_with(route_max_seconds=1e-6)
    token = make_token(database, "reader", [Scope.read])
    async with api_client(application, token) as c:
        r = await c.get("/routes", params={**TO_SEMINAR, "k": 3})
    assert r.status_code == 503
    assert r.headers["Retry-After"]
    body = r.json()
    assert body["title"] == "Out of time"
    assert body["limit"] == "LOM_ROUTE_MAX_SECONDS"
    assert body["lower"] == ["k", "max_hops"]


def test_the_costly_parameters_have_maxima_in_the_openapi_document(app):
    doc = app.openapi()
    params = {p["name"]: p["schema"] for p in doc["paths"]["/api/v1/routes"]["get"]["parameters"]}
    assert params["k"]["maximum"] == 10
    assert params["max_hops"]["anyOf"][0]["maximum"] == 10_000
    experiment = {
        p["name"]: p["schema"]
        for p in doc["paths"]["/api/v1/experiments/{name}"]["get"]["parameters"]
    }
    assert experiment["seconds"]["maximum"] == 300
    assert experiment["seeds"]["maximum"] == 50
    assert experiment["steps"]["maximum"] == 2000
    task = doc["components"]["schemas"]["AgentTask"]["properties"]["budget"]
    assert task["anyOf"][0]["maximum"] == 10_000_000


async def test_a_difficulty_past_the_bound_is_a_422_naming_the_field(client):
    r = await client.post(
        "/nodes",
        json={
            "id": "far",
            "name": "Far",
            "lom": {"adjacency": {"edges": [{"to": "far", "difficulty": 1.7e308}]}},
        },
    )
    assert r.status_code == 422
    assert r.json()["field"].endswith("edges[0].difficulty")
    assert (await client.get("/nodes/far")).status_code == 404
