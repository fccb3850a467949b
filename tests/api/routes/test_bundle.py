"""Import and export: round trips, all or nothing, upsert."""

import json

import pytest

from lom.access import Scope
from sim_bridge.seed import seed
from tests.conftest import api_client, make_token
from tests.factories import edge, feature, node, problem_fields, tag, wipe

pytestmark = pytest.mark.anyio


async def test_export_imports_back_unchanged(client, database, app):
    with database.write() as s:
        seed(s, app.state.services.blobs)
    first = await client.get("/export")
    assert first.status_code == 200
    exported = first.json()
    assert {n["id"] for n in exported["nodes"]} >= {"elma-head", "elma-leg-l1", "lab-access"}
    wipe(database)
    imported = await client.post("/import", json=exported)
    assert imported.status_code == 200, imported.text
    assert imported.json()["nodes_created"] == len(exported["nodes"])
    second = await client.get("/export")
    assert second.json() == exported


async def test_export_is_valid_json_even_when_empty(client):
    body = (await client.get("/export")).json()
    assert body == {"device_types": [], "nodes": []}


async def test_plain_graph_imports(client):
    bundle = {
        "nodes": [
            {
                "id": "g-a",
                "name": "A",
                "lom": {"adjacency": {"edges": [edge("g-b", 2), edge("g-c", 5)]}},
            },
            {"id": "g-b", "name": "B", "lom": {"adjacency": {"edges": [edge("g-c", 1)]}}},
            {"id": "g-c", "name": "C"},
        ]
    }
    response = await client.post("/import", json=bundle)
    assert response.status_code == 200, response.text
    assert response.json()["edges"] == 3
    assert (await client.get("/nodes/g-a/lom/adjacency")).json()["edges"][1]["to"] == "g-c"


@pytest.mark.parametrize(
    ("nodes", "status", "field"),
    [
        (
            [node("i-a"), node("i-b", edges=[edge("nowhere")])],
            422,
            "nodes[1].lom.adjacency.edges[0].to",
        ),
        ([node("i-a"), node("i-a")], 409, "nodes[1].id"),
        (
            [node("i-a", neuron_id="0000000000AA"), node("i-b", neuron_id="0000000000aa")],
            409,
            "nodes[1].neuron_id",
        ),
        (
            [node("i-a", features=[feature("urn:g")]), node("i-b", features=[feature("urn:g")])],
            409,
            "nodes[1].lom.static_features.features[0].guid",
        ),
        (
            [node("i-a", tags=[tag("t-1")]), node("i-b", tags=[tag("t-1")])],
            409,
            "nodes[1].lom.dynamic_features.tags[0].tag",
        ),
        (
            [node("i-a"), node("i-b", edges=[edge("i-a", 0)])],
            422,
            "nodes[1].lom.adjacency.edges[0].difficulty",
        ),
        ([node("i-a", device_type="nope")], 422, "nodes[0].device_type"),
    ],
)
async def test_a_bad_bundle_changes_nothing(client, snapshot, nodes, status, field):
    await client.post("/nodes", json=node("keep"))
    before = snapshot()
    response = await client.post("/import", json={"nodes": nodes})
    assert response.status_code == status, response.text
    assert field in problem_fields(response)
    assert snapshot() == before


async def test_create_mode_refuses_existing_ids_and_upsert_replaces(client, snapshot):
    await client.post("/nodes", json=node("u-a", name="old"))
    before = snapshot()
    refused = await client.post("/import", json={"nodes": [node("u-b"), node("u-a", name="new")]})
    assert refused.status_code == 409
    assert problem_fields(refused) == ["nodes[1].id"]
    assert snapshot() == before
    upserted = await client.post(
        "/import",
        params={"mode": "upsert"},
        json={"nodes": [node("u-b", edges=[edge("u-a")]), node("u-a", name="new")]},
    )
    assert upserted.status_code == 200, upserted.text
    assert upserted.json()["nodes_created"] == 1
    assert upserted.json()["nodes_replaced"] == 1
    replaced = (await client.get("/nodes/u-a")).json()
    assert (replaced["name"], replaced["revision"]) == ("new", 2)


async def test_import_moves_tags_out_of_existing_domains(client):
    await client.post("/nodes", json=node("holder", tags=[tag("t-move")]))
    response = await client.post(
        "/import", json={"nodes": [node("newcomer", tags=[tag("t-move")])]}
    )
    assert response.status_code == 200, response.text
    assert (await client.get("/features/dynamic", params={"tag": "t-move"})).json()[
        "node"
    ] == "newcomer"
    assert (await client.get("/nodes/holder")).json()["lom"]["dynamic_features"]["tags"] == []


async def test_device_type_that_differs_from_the_stored_one_conflicts(client, database, app):
    with database.write() as s:
        seed(s, app.state.services.blobs)
    exported = (await client.get("/export")).json()
    exported["device_types"][0]["versions"][0]["max_network_variables"] = 10
    response = await client.post("/import", json={"device_types": exported["device_types"]})
    assert response.status_code == 409
    assert problem_fields(response) == ["device_types[0].versions[0].version"]


async def test_malformed_and_unknown_fields_in_bundles(client):
    bad = await client.post(
        "/import", content=b'{"nodes": [', headers={"content-type": "application/json"}
    )
    assert bad.status_code == 400
    unknown = await client.post("/import", json={"nodes": [], "extra": 1})
    assert unknown.status_code == 422
    assert problem_fields(unknown) == ["extra"]
    assert json.loads(unknown.text)["status"] == 422


async def test_a_bundle_with_device_types_needs_the_registry_scope(app, client, database, snapshot):
    with database.write() as s:
        seed(s, app.state.services.blobs)
    exported = (await client.get("/export")).json()
    writer = make_token(database, "integrator", [Scope.write])
    before = snapshot()
    async with api_client(app, writer) as c:
        wiped_types = {"device_types": exported["device_types"], "nodes": []}
        refused = await c.post("/import", json=wiped_types, params={"mode": "upsert"})
        assert refused.status_code == 403, refused.text
        assert "registry" in refused.json()["detail"]
        assert snapshot() == before
        plain = await c.post("/import", json={"nodes": [{"id": "plain-1", "name": "P"}]})
        assert plain.status_code == 200, plain.text  # nodes alone are a writer's


@pytest.mark.parametrize(
    ("body", "offset", "why"),
    [
        (
            b'{"nodes": [{"id": "a", "name": "A"}',
            35,
            "it ends at byte 35, before the document does",
        ),
        (b'{"nodes": [{"id": "a", "name": "A",}]}', 35, "Expecting property name"),
        (b'{"nodes": [{"id": "\xff"}]}', 19, "not UTF-8 at byte 19"),
    ],
)
async def test_a_bundle_that_is_not_json_is_refused_with_where_it_breaks(
    client, snapshot, body, offset, why
):
    before = snapshot()
    refused = await client.post(
        "/import", content=body, headers={"content-type": "application/json"}
    )
    assert refused.status_code == 400, refused.text
    problem = refused.json()
    assert problem["byte_offset"] == offset
    assert why in problem["detail"]
    assert problem["type"].endswith("/problems/malformed")
    assert snapshot() == before
