"""GET /routes over the seeded laboratory: exact costs, constraints, spoken steps, bad input."""

import pytest

pytestmark = pytest.mark.anyio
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
