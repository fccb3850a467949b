"""The LOM of a node: whole, and one model at a time."""

import pytest

from tests.factories import block, create, edge, feature, nv, problem_fields

pytestmark = pytest.mark.anyio
MERGE = {"content-type": "application/merge-patch+json"}


async def test_whole_lom_is_the_document_lom_with_the_same_etag(client):
    b = await create(client)
    a = await create(client, edges=[edge(b["id"], 2.5, "door")])
    node = await client.get(f"/nodes/{a['id']}")
    lom = await client.get(f"/nodes/{a['id']}/lom")
    assert lom.status_code == 200
    assert lom.json() == node.json()["lom"]
    assert lom.headers["etag"] == node.headers["etag"]
    assert (
        await client.get(f"/nodes/{a['id']}/lom", headers={"If-None-Match": lom.headers["etag"]})
    ).status_code == 304


@pytest.mark.parametrize(
    ("path", "key"),
    [
        ("performance", "performance"),
        ("control", "control"),
        ("localisation", "localisation"),
        ("static-features", "static_features"),
        ("dynamic-features", "dynamic_features"),
        ("adjacency", "adjacency"),
    ],
)
async def test_each_model_reads_as_in_the_document(client, path, key):
    a = await create(client)
    response = await client.get(f"/nodes/{a['id']}/lom/{path}")
    assert response.status_code == 200
    assert response.json() == a["lom"][key]


async def test_unknown_model_is_404(client):
    a = await create(client)
    assert (await client.get(f"/nodes/{a['id']}/lom/weather")).status_code == 404


async def test_put_a_model_replaces_only_it(client):
    b = await create(client)
    a = await create(client, features=[feature("urn:t:keep")])
    response = await client.put(
        f"/nodes/{a['id']}/lom/adjacency", json={"edges": [edge(b["id"], 3, "lift")]}
    )
    assert response.status_code == 200, response.text
    assert response.json()["edges"][0]["kind"] == "lift"
    doc = (await client.get(f"/nodes/{a['id']}")).json()
    assert doc["revision"] == 2
    assert doc["lom"]["static_features"]["features"][0]["guid"] == "urn:t:keep"


async def test_patch_a_model_merges(client):
    a = await create(client)
    response = await client.patch(
        f"/nodes/{a['id']}/lom/localisation",
        json={
            "pose": {"parent": "site", "translation": [1, 2, 3]},
            "representations": [{"kind": "speech", "text": "By the window."}],
        },
        headers=MERGE,
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["pose"]["translation"] == [1.0, 2.0, 3.0]
    assert body["pose"]["rotation"] == {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0}
    again = await client.patch(
        f"/nodes/{a['id']}/lom/localisation",
        json={"pose": {"translation": [4, 5, 6]}},
        headers=MERGE,
    )
    assert again.json()["pose"]["parent"] == "site"
    assert again.json()["representations"][0]["text"] == "By the window."


async def test_model_errors_name_fields_relative_to_the_body(client, snapshot):
    b = await create(client)
    a = await create(client)
    before = snapshot()
    bad_type = await client.put(
        f"/nodes/{a['id']}/lom/adjacency", json={"edges": [edge(b["id"], -1)]}
    )
    assert problem_fields(bad_type) == ["edges[0].difficulty"]
    missing = await client.put(f"/nodes/{a['id']}/lom/adjacency", json={"edges": [edge("nowhere")]})
    assert missing.status_code == 422
    assert problem_fields(missing) == ["edges[0].to"]
    patched = await client.patch(
        f"/nodes/{a['id']}/lom/adjacency",
        json={"edges": [{"to": b["id"], "difficulty": "hard"}]},
        headers=MERGE,
    )
    assert patched.status_code == 422
    assert problem_fields(patched) == ["edges[0].difficulty"]
    assert snapshot() == before


async def test_model_put_respects_if_match(client):
    a = await create(client)
    stale = '"99.0"'
    response = await client.put(
        f"/nodes/{a['id']}/lom/adjacency", json={"edges": []}, headers={"If-Match": stale}
    )
    assert response.status_code == 412


async def test_control_model_round_trips_with_catalogue_numbers(client):
    a = await create(
        client, blocks=[block("lamp", nv("nviLamp"), nv("nvoLevel", "out", "SNVT_lev_percent"))]
    )
    control = (await client.get(f"/nodes/{a['id']}/lom/control")).json()
    variables = control["blocks"][0]["network_variables"]
    assert [(v["name"], v["type_number"]) for v in variables] == [("nviLamp", 95), ("nvoLevel", 81)]
    assert variables[0]["value"] == {"value": 0.0, "state": 0}
