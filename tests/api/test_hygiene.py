"""Request ids, security headers, access-log lines, CORS off by default, no tracebacks."""

import logging
from typing import Any

import httpx
import pytest

from api.deps import services_of
from api.hygiene import API_POLICY, DOCS_POLICY, VIEWER_POLICY, redacted
from api.logs import FORMATTERS
from tests.factories import create, node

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
    assert docs.headers["content-security-policy"] == DOCS_POLICY  # from this server alone


@pytest.mark.parametrize(
    ("given", "kept"), [("abc-123.x", True), ("has space", False), ("x" * 65, False)]
)
async def test_a_plain_client_request_id_is_kept(client, given, kept):
    response = await client.get("/nodes", headers={"X-Request-ID": given})
    assert (response.headers["x-request-id"] == given) is kept


async def test_each_request_logs_one_line_with_its_fields(client, caplog):
    with caplog.at_level(logging.INFO, logger="lom.access"):
        response = await client.get("/nodes?limit=2", headers={"X-Request-ID": "find-me"})
    lines = [r.access for r in caplog.records if r.name == "lom.access"]  # api.logs renders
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


SID = "0123456789abcdef" * 2
TUS = {"Tus-Resumable": "1.0.0"}


@pytest.mark.parametrize(
    ("path", "logged"),
    [
        (f"/api/v1/nodes/a/files/2/sessions/{SID}", "/api/v1/nodes/a/files/2/sessions/01234567…"),
        (
            f"/api/v1/nodes/a.b/files/9/sessions/{SID}/slices/3",
            "/api/v1/nodes/a.b/files/9/sessions/01234567…/slices/3",
        ),
        (f"/api/v1/nodes/a/uploads/{SID}", "/api/v1/nodes/a/uploads/01234567…"),
        (f"/api/v1/nodes/a/uploads/{SID}x/more", "/api/v1/nodes/a/uploads/01234567…/more"),
        ("/api/v1/nodes/a/files/2/sessions", "/api/v1/nodes/a/files/2/sessions"),
        ("/api/v1/nodes/a/uploads/01234567", "/api/v1/nodes/a/uploads/01234567"),
        (f"/api/v1/nodes/{SID}/files/2", f"/api/v1/nodes/{SID}/files/2"),
        ("/api/v1/nodes/sessions/variables/nvoTemperature", None),
        ("/api/v1/nodes/uploads/lom/localisation", None),
        (f"/api/v1/agents/{SID}", "/api/v1/agents/01234567…"),
        ("/api/v1/agents", None),
    ],
)
def test_the_log_keeps_only_the_start_of_a_session_or_upload_id(path, logged):
    assert redacted(path) == (path if logged is None else logged)


async def test_no_log_line_holds_a_whole_session_or_upload_id(client, caplog):
    a = await create(client)
    await client.put(
        f"/nodes/{a['id']}/files/2",
        params={"name": "d.bin"},
        content=b"x" * 40,
        headers={"content-type": "application/octet-stream"},
    )
    with caplog.at_level(logging.INFO, logger="lom.access"):
        opened = await client.post(
            f"/nodes/{a['id']}/files/2/sessions", json={"request": "open_to_send"}
        )
        url = opened.headers["location"].removeprefix("/api/v1")
        await client.get(f"{url}/slices/0")  # answered by the fast paths
        await client.post(f"{url}/ack", json={"window": 0, "next_packet": 6})
        await client.delete(url, params={"discard": "true"})
        created = await client.post(
            f"/nodes/{a['id']}/uploads",
            headers={**TUS, "Upload-Length": "1", "Upload-Metadata": "filename eC5iaW4="},
        )
        upload = created.headers["location"].removeprefix("/api/v1")
        assert (await client.head(upload, headers=TUS)).status_code == 200
    records = [r for r in caplog.records if r.name == "lom.access"]
    lines = [r.access for r in records]
    sid = url.rsplit("/", 1)[1]
    assert [line["path"] for line in lines[1:4]] == [
        f"/api/v1/nodes/{a['id']}/files/2/sessions/{sid[:8]}…{tail}"
        for tail in ("/slices/0", "/ack", "")
    ]
    assert lines[3]["query"] == "discard=true"
    uid = upload.rsplit("/", 1)[1]
    assert lines[-1]["path"] == f"/api/v1/nodes/{a['id']}/uploads/{uid[:8]}…"
    for formatter in FORMATTERS.values():  # nor any line either format writes
        written = "\n".join(formatter().format(r) for r in records)
        assert sid not in written
        assert uid not in written


class Broken:
    def __getattr__(self, name: str) -> Any:
        raise RuntimeError("secret internals at /srv/lom/storage/nodes.py line 42")


async def test_a_bug_is_a_500_problem_without_a_traceback(app, monkeypatch):
    monkeypatch.setattr(services_of(app), "route_graph", Broken())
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


async def test_cors_is_off_unless_configured(client, app_with):
    preflight = {"Origin": "https://elsewhere.example", "Access-Control-Request-Method": "GET"}
    response = await client.options("/nodes", headers=preflight)
    assert "access-control-allow-origin" not in response.headers
    app = app_with(cors_origins=["https://elsewhere.example"])
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://lom.test") as c:
        allowed = await c.options("/api/v1/nodes", headers=preflight)
        refused = await c.options(
            "/api/v1/nodes", headers={**preflight, "Origin": "https://evil.example"}
        )
    assert allowed.headers["access-control-allow-origin"] == "https://elsewhere.example"
    assert "access-control-allow-origin" not in refused.headers
