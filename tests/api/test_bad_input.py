"""The issue's list of bad input: each gets a 4xx problem+json naming the field,
and the store is exactly as it was before the request (on both databases).

A field of "" is the body itself (JSON pointer "#")."""

import base64
import json
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from api.limits import header_int, json_depth
from lom.errors import BadRequest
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


# --- integers in headers and nesting in JSON: 4xx as a mechanism, never a 500 ---

NOT_PLAIN_DIGITS = st.text(min_size=1, max_size=24).filter(
    lambda t: not (t.strip(" \t").isascii() and t.strip(" \t").isdigit())
)
UNICODE_DIGITS = st.characters(categories=("Nd", "No", "Nl")).filter(lambda c: not c.isascii())


@given(value=st.one_of(NOT_PLAIN_DIGITS, UNICODE_DIGITS, st.text(UNICODE_DIGITS, min_size=2)))
def test_a_header_integer_is_ascii_digits_or_a_400_naming_the_header(value):
    with pytest.raises(BadRequest) as refused:
        header_int("Upload-Length", value)
    assert refused.value.issues[0].loc == ("Upload-Length",)


@given(value=st.integers(min_value=0, max_value=10**18 - 1))
def test_a_header_integer_of_ascii_digits_is_read(value):
    assert header_int("Upload-Offset", str(value)) == value
    assert header_int("Upload-Offset", f" {value}\t".encode()) == value


def test_more_digits_than_a_header_integer_may_have_are_refused():
    with pytest.raises(BadRequest):
        header_int("Content-Length", "9" * 5000)  # past int()'s own limit of digits


TUS = {"Tus-Resumable": "1.0.0"}


def _wire(value: str) -> bytes:
    """A header value as a client puts it on the wire: latin-1 when it can (so "²" arrives
    as "²", which ``str.isdigit`` takes), else UTF-8."""
    try:
        return value.encode("latin-1")
    except UnicodeEncodeError:
        return value.encode()


BAD_NUMBERS = ["²", "٣", "१२", "1_0", "+5", "-1", "5e3", "0x10", "9" * 19, "9" * 5000, "", "①"]


@pytest.mark.parametrize("value", BAD_NUMBERS)
async def test_a_tus_upload_length_that_is_no_number_is_400(client, world, snapshot, value):
    a, _ = world
    before = snapshot()
    response = await client.post(
        f"/nodes/{a['id']}/uploads",
        headers={**TUS, "Upload-Length": _wire(value), "Upload-Metadata": "filename eC5iaW4="},
    )
    assert response.status_code == 400, response.text
    assert response.json()["field"] == "Upload-Length"
    assert snapshot() == before


@pytest.mark.parametrize("value", BAD_NUMBERS)
async def test_a_tus_upload_offset_that_is_no_number_is_400(client, world, value):
    a, _ = world
    created = await client.post(
        f"/nodes/{a['id']}/uploads",
        headers={**TUS, "Upload-Length": "4", "Upload-Metadata": "filename eC5iaW4="},
    )
    assert created.status_code == 201, created.text
    response = await client.patch(
        created.headers["location"].removeprefix("/api/v1"),
        content=b"abcd",
        headers={
            **TUS,
            "Upload-Offset": _wire(value),
            "Content-Type": "application/offset+octet-stream",
        },
    )
    assert response.status_code == 400, response.text
    assert response.json()["field"] == "Upload-Offset"
    head = await client.head(created.headers["location"].removeprefix("/api/v1"), headers=TUS)
    assert head.headers["upload-offset"] == "0"


@pytest.mark.parametrize("value", ["²", "1_0", "٣"])
async def test_a_tus_index_that_is_no_plain_number_is_422(client, world, value):
    a, _ = world
    metadata = f"filename eC5iaW4=,index {base64.b64encode(value.encode()).decode()}"
    response = await client.post(
        f"/nodes/{a['id']}/uploads",
        headers={**TUS, "Upload-Length": "4", "Upload-Metadata": metadata},
    )
    assert response.status_code == 422, response.text


@pytest.mark.parametrize("value", ["bytes=²-5", "bytes=٣-", "bytes=-" + "9" * 5000, "bytes=0-٣"])
async def test_a_range_of_other_digits_is_416(client, world, value):
    a, _ = world
    put = await client.put(
        f"/nodes/{a['id']}/files/2",
        params={"name": "r.bin"},
        content=b"0123456789",
        headers={"content-type": "application/octet-stream"},
    )
    assert put.status_code == 200
    got = await client.get(f"/nodes/{a['id']}/files/2", headers={"range": _wire(value)})
    assert got.status_code == 416, got.text


def _nested(depth: int, leaf: Any = 1) -> Any:
    value = leaf
    for i in range(depth):
        value = [value] if i % 2 else {"v": value}
    return value


@pytest.mark.parametrize("depth", [65, 250, 989, 5000])
async def test_a_variable_value_nested_too_deep_is_422_naming_the_setting(
    client, world, snapshot, depth
):
    a, _ = world
    before = snapshot()
    body = b'{"value": ' + b"[" * depth + b"1" + b"]" * depth + b"}"
    response = await client.put(f"/nodes/{a['id']}/variables/nviValue", content=body, headers=JSON)
    assert response.status_code == 422, response.text
    problem = response.json()
    assert problem["field"] == ""
    assert "LOM_MAX_JSON_DEPTH" in problem["detail"]
    assert snapshot() == before


@pytest.mark.parametrize(
    ("method", "path"),
    [("POST", "/nodes"), ("PATCH", "/nodes/bad-a"), ("POST", "/agents"), ("POST", "/import")],
)
async def test_every_json_body_is_bounded_in_depth(client, world, snapshot, method, path):
    before = snapshot()
    media = "application/merge-patch+json" if method == "PATCH" else "application/json"
    response = await client.request(
        method, path, content=json.dumps(_nested(300)).encode(), headers={"content-type": media}
    )
    assert response.status_code == 422, response.text
    assert "LOM_MAX_JSON_DEPTH" in response.json()["detail"]
    assert snapshot() == before


async def test_brackets_inside_strings_are_no_nesting(client, world):
    name = "[" * 100 + '\\"{' * 50
    response = await client.post("/nodes", json=node("deep-name", name=name[:200]))
    assert response.status_code in (201, 422), response.text
    assert "LOM_MAX_JSON_DEPTH" not in response.text


@given(depth=st.integers(min_value=0, max_value=400), strings=st.lists(st.text(), max_size=4))
def test_json_depth_is_the_nesting_of_the_value(depth, strings):
    value = _nested(depth, strings)
    expected = depth + (1 if isinstance(value, list) or depth == 0 else 0)
    measured = json_depth(json.dumps(value).encode())
    assert measured == _depth_of(value)
    assert measured >= min(depth, expected)


def _depth_of(value: Any) -> int:
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, list | dict):
            deepest = max(deepest, level)
            stack.extend(
                (child, level + 1) for child in (item.values() if isinstance(item, dict) else item)
            )
    return deepest
