"""Request ids, security headers, access-log lines, CORS off by default, no tracebacks."""

import json
import logging

import httpx
import pytest

from api.deps import get_route_graph
from api.hygiene import API_POLICY, VIEWER_POLICY
from api.main import create_app
from storage.config import Settings
from tests.factories import node

pytestmark = pytest.mark.anyio


async def test_every_answer_has_a_request_id_and_security_headers(client):
    created = await client.post("/nodes", json=node("hyg-1"))
    for response in (
        created,
        await client.get("/nodes/hyg-1/lom"),  # a fast path, ahead of the router
        await client.get("/nodes/nowhere"),  # a problem
        await client.get("http://lom.test/viewer/"),
    ):
        assert len(response.headers["x-request-id"]) == 16
        assert response.headers["x-content-type-options"] == "nosniff"
        assert response.headers["x-frame-options"] == "DENY"
        assert response.headers["referrer-policy"] == "no-referrer"
    assert created.headers["content-security-policy"] == API_POLICY
    viewer = await client.get("http://lom.test/viewer/")
    assert viewer.headers["content-security-policy"] == VIEWER_POLICY
    docs = await client.get("http://lom.test/docs")
    assert "content-security-policy" not in docs.headers  # Swagger UI comes from its CDN


@pytest.mark.parametrize(
    ("given", "kept"), [("abc-123.x", True), ("has space", False), ("x" * 65, False)]
)
async def test_a_plain_client_request_id_is_kept(client, given, kept):
    response = await client.get("/nodes", headers={"X-Request-ID": given})
    assert (response.headers["x-request-id"] == given) is kept


async def test_each_request_logs_one_json_line(client, caplog):
    with caplog.at_level(logging.INFO, logger="lom.access"):
        response = await client.get("/nodes?limit=2", headers={"X-Request-ID": "find-me"})
    lines = [json.loads(r.getMessage()) for r in caplog.records if r.name == "lom.access"]
    assert len(lines) == 1
    line = lines[0]
    assert line["request_id"] == "find-me" == response.headers["x-request-id"]
    assert (line["method"], line["path"], line["query"], line["status"]) == (
        "GET",
        "/api/v1/nodes",
        "limit=2",
        200,
    )
    assert line["ms"] >= 0


async def test_a_bug_is_a_500_problem_without_a_traceback(app):
    def broken():
        raise RuntimeError("secret internals at /srv/lom/storage/nodes.py line 42")

    app.dependency_overrides[get_route_graph] = broken
    transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
    async with httpx.AsyncClient(transport=transport, base_url="http://lom.test") as c:
        response = await c.get("/api/v1/routes/graph")
    assert response.status_code == 500
    assert response.headers["content-type"] == "application/problem+json"
    body = response.json()
    assert body["detail"] == "the server failed to handle this request"
    assert body["request_id"] == response.headers["x-request-id"]
    assert "secret" not in response.text
    assert "Traceback" not in response.text


async def test_cors_is_off_unless_configured(client, database, database_url):
    preflight = {"Origin": "https://elsewhere.example", "Access-Control-Request-Method": "GET"}
    response = await client.options("/nodes", headers=preflight)
    assert "access-control-allow-origin" not in response.headers
    app = create_app(
        Settings(database_url=database_url, cors_origins=["https://elsewhere.example"]),
        database=database,
    )
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://lom.test") as c:
        allowed = await c.options("/api/v1/nodes", headers=preflight)
        refused = await c.options(
            "/api/v1/nodes", headers={**preflight, "Origin": "https://evil.example"}
        )
    assert allowed.headers["access-control-allow-origin"] == "https://elsewhere.example"
    assert "access-control-allow-origin" not in refused.headers
