"""The issue's list of bad input: each gets a 4xx problem+json naming the field,
and the store is exactly as it was before the request (on both databases).

A field of "" is the body itself (JSON pointer "#")."""

import pytest

from tests.factories import block, create, edge, feature, node, nv, problem_fields

pytestmark = pytest.mark.anyio
JSON = {"content-type": "application/json"}


@pytest.fixture
async def world(client):
    """Two nodes (one with a neuron id, a feature and an edge) to collide with."""
    b = await create(
        client, node_id="bad-b", neuron_id="0A0B0C0D0E0F", features=[feature("urn:bad:phone")]
    )
    a = await create(client, node_id="bad-a", edges=[edge(b["id"])])
    return a, b


CASES = [
    pytest.param("POST", "/nodes", b'{"id": "x", "name": ', 400, [], id="malformed-json"),
    pytest.param("POST", "/nodes", node("x", colour="red"), 422, ["colour"], id="unknown-field"),
    pytest.param(
        "POST",
        "/nodes",
        node("x", lom={"adjacency": {"edges": [], "weight": 1}}),
        422,
        ["lom.adjacency.weight"],
        id="unknown-nested-field",
    ),
    pytest.param("POST", "/nodes", {"id": "x", "name": 5}, 422, ["name"], id="wrong-type"),
    pytest.param("POST", "/nodes", {"id": "x"}, 422, ["name"], id="missing-field"),
    pytest.param("POST", "/nodes", node("bad-a"), 409, ["id"], id="duplicate-id"),
    pytest.param(
        "POST",
        "/nodes",
        node("x", neuron_id="0a0b0c0d0e0f"),
        409,
        ["neuron_id"],
        id="duplicate-neuron-id",
    ),
    pytest.param(
        "POST",
        "/nodes",
        node("x", features=[feature("urn:bad:phone")]),
        409,
        ["lom.static_features.features[0].guid"],
        id="duplicate-guid",
    ),
    pytest.param(
        "POST",
        "/nodes",
        node("x", edges=[edge("ghost")]),
        422,
        ["lom.adjacency.edges[0].to"],
        id="edge-to-missing-node",
    ),
    pytest.param(
        "POST",
        "/nodes",
        node("x", edges=[edge("bad-a", 0)]),
        422,
        ["lom.adjacency.edges[0].difficulty"],
        id="zero-difficulty",
    ),
    pytest.param(
        "POST",
        "/nodes",
        node("x", edges=[edge("bad-a", -2)]),
        422,
        ["lom.adjacency.edges[0].difficulty"],
        id="negative-difficulty",
    ),
    pytest.param(
        "POST",
        "/nodes",
        b'{"id": "x", "name": "x", "lom": {"adjacency": {"edges": '
        b'[{"to": "bad-a", "difficulty": Infinity}]}}}',
        422,
        ["lom.adjacency.edges[0].difficulty"],
        id="infinite-difficulty",
    ),
    pytest.param(
        "POST",
        "/nodes",
        b'{"id": "x", "name": "x", "lom": {"adjacency": {"edges": '
        b'[{"to": "bad-a", "difficulty": NaN}]}}}',
        422,
        ["lom.adjacency.edges[0].difficulty"],
        id="nan-difficulty",
    ),
    pytest.param(
        "POST",
        "/nodes",
        node("x", blocks=[block("b", *(nv(f"nvi{i}") for i in range(64)))]),
        422,
        ["lom.control"],
        id="too-many-variables",
    ),
    pytest.param(
        "POST",
        "/nodes",
        node(
            "x",
            lom={
                "performance": {
                    "reference": {"ref": "perf://nobody/none@1.0.0", "sha256": "0" * 64}
                }
            },
        ),
        422,
        ["lom.performance.reference.ref"],
        id="unresolved-reference",
    ),
    pytest.param(
        "PUT",
        "/nodes/bad-a",
        {**node("bad-a"), "revision": 7},
        412,
        ["revision"],
        id="stale-body-revision",
    ),
    pytest.param(
        "PUT",
        "/nodes/bad-a/lom/adjacency",
        {"edges": [edge("bad-a")]},
        422,
        ["edges[0].to"],
        id="self-loop",
    ),
    pytest.param(
        "PATCH",
        "/nodes/bad-a",
        {"lom": {"adjacency": {"edges": [{"to": "bad-b"}]}}},
        422,
        ["lom.adjacency.edges[0].difficulty"],
        id="patch-to-invalid",
    ),
    pytest.param("PATCH", "/nodes/bad-a", [1, 2], 422, [""], id="patch-not-an-object"),
    pytest.param("PUT", "/nodes/ghost", node("ghost"), 404, ["id"], id="put-missing-node"),
    pytest.param("GET", "/nodes/NOT_A_SLUG", None, 422, ["node_id"], id="bad-path-id"),
    pytest.param("GET", "/nodes?limit=0", None, 422, ["limit"], id="bad-limit"),
]


@pytest.mark.parametrize(("method", "url", "body", "status", "fields"), CASES)
async def test_bad_input_is_refused_and_changes_nothing(
    client, world, snapshot, method, url, body, status, fields
):
    before = snapshot()
    if isinstance(body, bytes):
        response = await client.request(method, url, content=body, headers=JSON)
    elif body is None:
        response = await client.request(method, url)
    else:
        response = await client.request(method, url, json=body)
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    problem = response.json()
    assert problem["status"] == status
    assert problem["title"]
    assert problem["detail"]
    assert problem_fields(response) == fields
    if fields:
        assert problem["field"] == fields[0]
    assert snapshot() == before


async def test_stale_if_match_is_412_and_changes_nothing(client, world, snapshot):
    a, _ = world
    before = snapshot()
    response = await client.patch(
        f"/nodes/{a['id']}", json={"name": "x"}, headers={"If-Match": '"1.0"', **JSON}
    )
    assert response.status_code == 412
    assert problem_fields(response) == ["If-Match"]
    assert snapshot() == before
