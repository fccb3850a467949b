"""What every route shares, walked from the OpenAPI document so that none is forgotten:
HEAD wherever GET, a 405 that names every method the path answers."""

from __future__ import annotations

from typing import Any

import anyio
import pytest

from tests.api.test_auth import operations, url
from tests.factories import block, create, nv

pytestmark = pytest.mark.anyio
STREAMS = {"/events", "/sims/{run_id}/stream"}
"""GETs that stream for as long as the client stays: HEAD alone is asked of them."""
QUERIES = {"/events": {"node": "lab-office"}, "/routes": {"from": "lab-office", "to": "lab-office"}}


def gets(app: Any) -> list[str]:
    return sorted(path for method, path, _ in operations(app) if method == "get")


async def _file(client) -> None:
    stored = await client.put(
        "/nodes/lab-office/files/2",
        params={"name": "data.bin"},
        content=b"x" * 1000,
        headers={"content-type": "application/octet-stream"},
    )
    assert stored.status_code in (200, 201), stored.text


async def test_every_get_answers_head_with_its_status_and_headers_and_no_body(app, client):
    await create(client, id="lab-office", name="Office")
    await _file(client)
    answered = 0
    for path in gets(app):
        with anyio.fail_after(10):
            head = await client.head(url(path), params=QUERIES.get(path))
        assert head.content == b"", path
        if path in STREAMS:
            assert head.status_code in (200, 404), (path, head.status_code)
            continue
        get = await client.get(url(path), params=QUERIES.get(path))
        assert head.status_code == get.status_code, (path, get.text[:300])
        assert head.headers.get("content-type") == get.headers.get("content-type"), path
        answered += get.status_code == 200
    assert len(gets(app)) > 40
    assert answered > 20  # not only the 404s of made-up ids


async def test_head_of_a_file_is_its_length_without_its_bytes(client):
    await create(client, id="lab-office", name="Office")
    await _file(client)
    head = await client.head("/nodes/lab-office/files/2")
    assert head.status_code == 200
    assert head.headers["content-length"] == "1000"
    assert head.content == b""


async def test_head_of_the_event_stream_ends_at_once(client):
    await create(client, id="lab-office", name="Office")
    with anyio.fail_after(5):
        head = await client.head("/events", params={"node": "lab-office"})
    assert head.status_code == 200
    assert head.headers["content-type"].startswith("text/event-stream")


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("DELETE", "/sims", "GET, HEAD, POST"),
        ("PUT", "/health", "GET, HEAD"),
        ("POST", "/nodes/lab-office", "DELETE, GET, HEAD, PATCH, PUT"),
    ],
)
async def test_a_405_allows_every_method_of_the_path(client, method, path, allow):
    answer = await client.request(method, path)
    assert answer.status_code == 405
    assert answer.headers["allow"] == allow
    assert answer.headers["content-type"] == "application/problem+json"


def response_schema(document: dict[str, Any], op: dict[str, Any]) -> dict[str, Any] | None:
    content = op["responses"].get("200", {}).get("content", {}).get("application/json")
    if not content or "schema" not in content:
        return None
    schema: dict[str, Any] = content["schema"]
    while "$ref" in schema:
        schema = document["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]]
    return schema


def test_every_list_is_an_envelope_and_every_paged_one_has_a_cursor(app):
    document = app.openapi()
    paged = []
    for path, ops in document["paths"].items():
        op = ops.get("get")
        schema = op and response_schema(document, op)
        if schema is None:
            continue
        assert schema.get("type") != "array", f"GET {path} answers a bare array"
        parameters = {p["name"] for p in op.get("parameters", ())}
        if "limit" in parameters:
            assert "cursor" in parameters, path
            pages = (
                [
                    document["components"]["schemas"][s["$ref"].rsplit("/", 1)[1]]
                    for s in schema["anyOf"]
                ]
                if "anyOf" in schema
                else [schema]
            )  # /features/dynamic: one tag, or a page of them
            assert any({"items", "next_cursor"} <= set(s["properties"]) for s in pages), path
            paged.append(path)
    assert len(paged) >= 7, paged


async def test_every_paged_list_is_walked_through_its_link_headers(app, client):
    for i in range(3):
        await create(
            client,
            id=f"page-{i}",
            name=f"Page {i}",
            features=[{"guid": f"urn:page:{i}", "kind": "door", "label": "Door"}],
            tags=[{"tag": f"tag-page-{i}", "kind": "person"}],
            blocks=[block("meter", nv("nvoTemp", "out", "SNVT_temp_p"))],
        )
        reported = [{"node": f"page-{i}", "nv": "nvoTemp", "value": 20.0 + k} for k in range(3)]
        assert (await client.post("/values", json=reported)).status_code == 200
        for name in ("Page", "Page!"):
            changed = await client.patch(f"/nodes/page-{i}", json={"name": f"{name} {i}"})
            changed.raise_for_status()
        made = await client.post("/device-types", json={"name": f"page-dt-{i}", "version": "1.0.0"})
        assert made.status_code == 201, made.text
    document = app.openapi()
    walked = {}
    for path, ops in document["paths"].items():
        parameters = {p["name"] for p in ops.get("get", {}).get("parameters", ())}
        if "cursor" not in parameters:
            continue
        path = path.removeprefix("/api/v1").replace("{node_id}", "page-0")
        if "{" in path:
            path = url(path)
        whole = await client.get(path, params={"limit": 1000})
        assert whole.status_code == 200, (path, whole.text)
        assert "link" not in whole.headers
        everything = whole.json()["items"]
        seen, pages = [], 0
        answer = await client.get(path, params={"limit": 1})
        while True:
            assert answer.status_code == 200, (path, answer.text)
            body = answer.json()
            seen += body["items"]
            pages += 1
            if body["next_cursor"] is None:
                assert "link" not in answer.headers, path
                break
            link = answer.headers["link"]
            assert link.endswith('>; rel="next"'), link
            assert f"cursor={body['next_cursor']}" in link, link
            assert "limit=1" in link, link
            answer = await client.get("http://lom.test" + link[1 : link.index(">")])
        assert seen == everything, path
        walked[path] = pages
    many = [path for path, pages in walked.items() if pages >= 3]
    assert {
        "/nodes",
        "/nodes/page-0/history",
        "/nodes/page-0/nv/nvoTemp/series",
        "/features/static",
        "/device-types",
    } <= set(many)
    assert "/snvt" in many, walked
    assert len(walked) >= 7, walked


async def test_every_operation_refuses_a_query_parameter_it_does_not_take(app, client):
    await create(client, id="lab-office", name="Office")
    refused = 0
    for method, path, _ in operations(app):
        if path in STREAMS or (method, path) == ("get", "/nodes/{node_id}/localisation/mesh"):
            continue
        answer = await client.request(method.upper(), url(path), params={"q": "kind==place"})
        assert answer.status_code == 422, (method, path, answer.status_code, answer.text[:200])
        refused += 1
        if method == "head":  # the problem is not sent
            continue
        problem = answer.json()
        assert problem["field"] == "q", (method, path, problem)
        assert problem["errors"] == [
            {"field": "q", "in": "query", "detail": "not a query parameter of this operation"}
        ]
    assert refused > 80


async def test_every_unknown_parameter_is_named_and_the_known_ones_still_work(client):
    answer = await client.get("/nodes", params={"limit": 5, "q": "x", "since": "2026"})
    assert answer.status_code == 422
    assert [e["field"] for e in answer.json()["errors"]] == ["q", "since"]
    assert answer.json()["detail"] == "q: not a query parameter of this operation (and 1 more)"
    assert (await client.get("/nodes", params={"limit": 5})).status_code == 200


async def test_the_fast_paths_refuse_an_unknown_parameter_too(client):
    await create(client, id="lab-office", name="Office")
    for path in ("/nodes/lab-office", "/nodes/lab-office/lom", "/robots/elma/scene.glb"):
        answer = await client.get(path, params={"bogus": "1"})
        assert answer.status_code == 422, path
        assert answer.json()["field"] == "bogus", path


async def test_a_mesh_takes_joint_angles_of_any_name_and_checks_them(client):
    await create(client, id="lab-office", name="Office")
    mesh = "/nodes/lab-office/localisation/mesh"
    answer = await client.get(mesh, params={"alpha": "x"})
    assert answer.status_code == 422
    assert answer.json()["errors"] == [
        {"field": "alpha", "in": "query", "detail": "alpha is an angle in degrees, not 'x'"}
    ]
    # a number passes the parameter check; the office has no mesh to turn
    assert (await client.get(mesh, params={"alpha": "10"})).status_code == 404


@pytest.mark.parametrize(
    ("request_args", "field", "part"),
    [
        ({"method": "GET", "url": "/nodes", "params": {"limit": 0}}, "limit", "query"),
        ({"method": "GET", "url": "/nodes", "params": {"cursor": "%%%"}}, "cursor", "query"),
        (
            {"method": "GET", "url": "/routes", "params": {"from": "nowhere", "to": "x"}},
            "from",
            "query",
        ),
        (
            {
                "method": "PUT",
                "url": "/nodes/lab-office",
                "json": {"id": "lab-office", "name": "O"},
                "headers": {"If-Match": '"stale"'},
            },
            "If-Match",
            "header",
        ),
    ],
)
async def test_a_parameter_or_header_is_named_with_in_not_a_body_pointer(
    client, request_args, field, part
):
    await create(client, id="lab-office", name="Office")
    answer = await client.request(**request_args)
    assert answer.status_code in (404, 412, 422), answer.text
    problem = answer.json()
    assert problem["field"] == field
    assert problem["errors"][0] == {
        "field": field,
        "in": part,
        "detail": problem["errors"][0]["detail"],
    }


async def test_a_body_field_keeps_its_pointer(client):
    answer = await client.post("/nodes", json={"id": "x", "name": 5})
    assert answer.status_code == 422
    assert answer.json()["errors"][0]["pointer"] == "#/name"
    assert "in" not in answer.json()["errors"][0]


async def test_a_problem_of_ours_has_a_type_that_documents_it(client):
    missing = (await client.get("/nodes/no-such-node")).json()
    assert missing["type"] == "/api/v1/problems/not-found"
    assert missing["title"] == "Not found"
    about = await client.get("http://lom.test" + missing["type"])
    assert about.status_code == 200
    assert about.json() == {
        "type": missing["type"],
        "title": "Not found",
        "status": 404,
        "description": about.json()["description"],
    }
    assert "does not exist" in about.json()["description"]


async def test_about_blank_is_only_ever_titled_with_the_status_phrase(client):
    unknown = (await client.get("/no/such/path")).json()
    assert unknown["type"] == "about:blank"
    assert unknown["title"] == "Not Found"
    refused = (await client.request("PUT", "/health")).json()
    assert (refused["type"], refused["title"]) == ("about:blank", "Method Not Allowed")


async def test_every_problem_type_is_listed_and_each_resolves(client):
    listed = (await client.get("/problems")).json()["items"]
    slugs = [t["type"].rsplit("/", 1)[1] for t in listed]
    assert {"not-found", "invalid", "no-route", "over-budget", "rate-limited"} <= set(slugs)
    assert "lom-error" not in slugs
    for kind in listed:
        one = await client.get("http://lom.test" + kind["type"])
        assert one.json() == kind
        assert kind["title"], kind
        assert kind["description"], kind
        assert 400 <= kind["status"] < 600, kind
    assert (await client.get("/problems/no-such-kind")).json()["field"] == "slug"
