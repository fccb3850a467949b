"""Tokens and scopes: every route is walked from the OpenAPI document, so none is forgotten."""

from __future__ import annotations

from contextlib import contextmanager
from datetime import timedelta
from typing import Any

import pytest
from sqlalchemy.exc import OperationalError

from api.prefix import API_PREFIX
from lom.access import Scope, TokenCreate
from storage import tokens
from storage.tokens import TokenBook
from storage.types import utcnow
from tests.conftest import api_client, make_token
from tests.factories import create, feature, tag

pytestmark = pytest.mark.anyio
SAFE = {"get", "head", "options"}
READ_WRITES = {
    # not GET, but a reader's own conversation: open a read session, move, ack, close; send an
    # agent (a search that changes no model). A new one must be added here on purpose.
    ("post", "/agents"),
    ("post", "/nodes/{node_id}/files/{index}/sessions"),
    ("put", "/nodes/{node_id}/files/{index}/sessions/{sid}/position"),
    ("post", "/nodes/{node_id}/files/{index}/sessions/{sid}/ack"),
    ("delete", "/nodes/{node_id}/files/{index}/sessions/{sid}"),
    # a batch of values: each item's variable asks write (an input) or report (an output)
    ("post", "/values"),
}
PARAMS = {
    "node_id": "lab-office",
    "index": "2",
    "sid": "0" * 32,
    "n": "0",
    "uid": "0" * 32,
    "name": "nvoTemp",
    "version": "1.0.0",
    "model": "m",
    "robot": "elma",
    "format": "glb",
    "run_id": "sim-1",
    "leg": "l1",
    "job_id": "0" * 32,
    "guid": "g-1",
    "tag": "t-1",
    "token_id": "0" * 12,
    "slug": "not-found",
}
TOKEN_SHAPED_BUT_UNKNOWN = "lom_000000000000_" + "A" * 43


def operations(app: Any) -> list[tuple[str, str, str]]:
    """(method, path without the prefix, the one scope it declares) for every operation."""
    out = []
    for path, ops in app.openapi()["paths"].items():
        for method, op in ops.items():
            security = op.get("security")
            assert security, f"{method} {path} declares no scope"
            if len(security) == 2:  # reads need no token here: OpenAPI says so with {}
                assert security[1] == {}, (method, path, security)
                assert security[0] == {"token": ["read"]}, (method, path, security)
            else:
                assert len(security) == 1, (method, path, security)
            (scopes,) = security[0].values()
            assert len(scopes) == 1, (method, path, scopes)
            assert scopes[0] in set(Scope), (method, path, scopes)
            out.append((method, path.removeprefix(API_PREFIX), scopes[0]))
    return out


def url(path: str) -> str:
    for name, value in PARAMS.items():
        path = path.replace(f"{{{name}}}", value)
    assert "{" not in path, f"no value for a parameter of {path}"
    return path


def test_every_operation_declares_exactly_one_scope(app):
    found = operations(app)
    assert len(found) > 80
    read_writes = {(m, p) for m, p, s in found if s == "read" and m not in SAFE}
    assert read_writes == READ_WRITES


def test_the_scopes_are_shown_in_the_openapi_document(app):
    spec = app.openapi()
    assert spec["components"]["securitySchemes"]["token"]["scheme"] == "bearer"
    release = spec["paths"][f"{API_PREFIX}/device-types/{{name}}/versions/{{version}}/release"]
    assert release["post"]["security"] == [{"token": ["admin"]}]
    assert spec["paths"][f"{API_PREFIX}/nodes"]["get"]["security"] == [{"token": ["read"]}, {}]


def test_where_reads_need_a_token_openapi_says_so(app_with):
    spec = app_with(reads_need_token=True).openapi()
    assert spec["paths"][f"{API_PREFIX}/nodes"]["get"]["security"] == [{"token": ["read"]}]


def _refused(response: Any, status: int, where: str) -> None:
    assert response.status_code == status, (where, response.status_code, response.text)
    assert response.headers["content-type"] == "application/problem+json", where
    if status == 401:
        assert response.headers["www-authenticate"] == 'Bearer realm="lom"'


async def test_every_write_refuses_no_token_a_bad_one_a_revoked_one_and_a_narrow_one(
    app, client, database, snapshot
):
    await create(client, id="lab-office", name="Office")
    reader = make_token(database, "reader", [Scope.read])
    revoked = make_token(database, "gone", [Scope.admin])
    with database.write() as s:
        tokens.revoke(s, revoked.split("_")[1], utcnow())
    narrow = {
        "write": make_token(database, "sim only", [Scope.sim]),
        "sim": make_token(database, "write only", [Scope.write]),
        "registry": make_token(database, "write and sim", [Scope.write, Scope.sim]),
        "admin": make_token(database, "all but admin", [Scope.write, Scope.sim, Scope.registry]),
    }
    before = snapshot()
    writes = [(m, p, s) for m, p, s in operations(app) if s != "read"]
    assert len(writes) > 35
    callers = {
        "nobody": (api_client(app, None), 401),
        "a malformed token": (api_client(app, "not-a-token"), 401),
        "an unknown token": (api_client(app, TOKEN_SHAPED_BUT_UNKNOWN), 401),
        "a revoked token": (api_client(app, revoked), 401),
        "a read token": (api_client(app, reader), 403),
    }
    for method, path, scope in writes:
        target = url(path)
        for who, (caller, status) in callers.items():
            answer = await caller.request(method.upper(), target)
            _refused(answer, status, f"{method} {path}: {who}")
        answer = await api_client(app, narrow[scope]).request(method.upper(), target)
        _refused(answer, 403, f"{method} {path}: not {scope}")
    assert snapshot() == before


async def test_a_read_write_refuses_nobody_only_when_reads_need_a_token(app, database):
    opened = await api_client(app, None).post(
        "/nodes/nowhere/files/2/sessions", json={"request": "open_to_send"}
    )
    assert opened.status_code == 404  # anonymous may read: the node is what is missing
    receive = await api_client(app, None).post(
        "/nodes/nowhere/files/2/sessions", json={"request": "open_to_receive"}
    )
    _refused(receive, 401, "a receive session is a write")


async def test_an_admin_makes_lists_and_revokes_tokens(client, app):
    made = await client.post("/tokens", json={"name": "integrator", "scopes": ["write"]})
    assert made.status_code == 201, made.text
    body = made.json()
    assert body["token"].startswith(f"lom_{body['id']}_")
    assert made.headers["location"] == f"/api/v1/tokens/{body['id']}"
    assert made.headers["cache-control"] == "no-store"
    listed = (await client.get("/tokens")).json()["items"]
    mine = next(t for t in listed if t["id"] == body["id"])
    assert "token" not in mine
    assert mine["scopes"] == ["write"]
    async with api_client(app, body["token"]) as holder:
        assert (await create(holder, id="by-token", name="Made with it"))["id"] == "by-token"
        assert (await holder.get("/tokens")).status_code == 403  # tokens are admin's
        assert (await client.delete(f"/tokens/{body['id']}")).status_code == 204
        gone = await holder.get("/nodes/by-token")
        _refused(gone, 401, "revoked")
        assert gone.json()["detail"] == "the token has been revoked"
    listed = (await client.get("/tokens", params={"revoked": "true"})).json()["items"]
    assert next(t for t in listed if t["id"] == body["id"])["revoked_at"] is not None


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"name": "x", "scopes": []}, "scopes"),
        ({"name": "x", "scopes": ["root"]}, "scopes[0]"),
        ({"name": "x", "scopes": ["read"], "node_prefixes": ["Bad Prefix"]}, "node_prefixes[0]"),
        ({"name": "x", "scopes": ["read"], "expires_at": "2027-01-01T00:00:00"}, "expires_at"),
        ({"scopes": ["read"]}, "name"),
    ],
)
async def test_a_bad_token_request_names_the_field_and_makes_nothing(client, snapshot, body, field):
    before = snapshot()
    response = await client.post("/tokens", json=body)
    assert response.status_code == 422
    assert response.json()["field"] == field
    assert snapshot() == before


async def test_revoking_an_unknown_token_is_404_and_a_malformed_id_422(client):
    assert (await client.delete("/tokens/" + "0" * 12)).status_code == 404
    assert (await client.delete("/tokens/zz")).status_code == 422


async def test_an_expired_token_is_refused(app, database):
    spec = TokenCreate(name="old", scopes=[Scope.read], expires_at=utcnow() - timedelta(seconds=1))
    with database.write() as s:
        old = tokens.create(s, spec, utcnow() - timedelta(days=1)).token
    async with api_client(app, old) as c:
        response = await c.get("/nodes")
    _refused(response, 401, "expired")
    assert response.json()["detail"] == "the token has expired"


async def test_a_token_limited_by_prefix_reaches_only_its_nodes(app, client, database):
    for node_id in ("bldg-a.1", "bldg-a.2", "bldg-b.1"):
        await create(client, id=node_id, name=node_id)
    token = make_token(database, "a only", [Scope.write], node_prefixes=["bldg-a."])
    async with api_client(app, token) as c:
        listed = (await c.get("/nodes")).json()["items"]
        assert [n["id"] for n in listed] == ["bldg-a.1", "bldg-a.2"]
        assert (await c.get("/nodes/bldg-a.1")).status_code == 200
        for method, path in [
            ("GET", "/nodes/bldg-b.1"),  # the fast path leaves a limited caller to the routes
            ("GET", "/nodes/bldg-b.1/lom"),
            ("GET", "/nodes/bldg-b.1/files/0"),
            ("PATCH", "/nodes/bldg-b.1"),
            ("GET", "/nodes/nowhere"),  # refused, not 404: no telling which nodes exist
        ]:
            response = await c.request(
                method, path, json={}, headers={"content-type": "application/merge-patch+json"}
            )
            _refused(response, 403, f"{method} {path}")
            assert response.json()["field"] == "node_id"
        made = await c.post("/nodes", json={"id": "bldg-b.2", "name": "x"})
        _refused(made, 403, "create outside")
        assert made.json()["field"] == "id"
        assert (await c.post("/nodes", json={"id": "bldg-a.3", "name": "x"})).status_code == 201
        _refused(await c.get("/export"), 403, "export")
        _refused(await c.get("/routes", params={"from": "bldg-a.1", "to": "bldg-b.1"}), 403, "to")


async def test_a_token_limited_to_a_site_cannot_move_a_node_out_of_it(app, client, database):
    await create(client, id="n-north", name="North", location={"site": "north"})
    await create(client, id="n-south", name="South", location={"site": "south"})
    token = make_token(database, "north", [Scope.write], sites=["north"])
    patch = {"content-type": "application/merge-patch+json"}
    async with api_client(app, token) as c:
        assert [n["id"] for n in (await c.get("/nodes")).json()["items"]] == ["n-north"]
        ok = await c.patch("/nodes/n-north", json={"name": "North 2"}, headers=patch)
        assert ok.status_code == 200, ok.text
        moved = await c.patch("/nodes/n-north", json={"location": {"site": "south"}}, headers=patch)
        _refused(moved, 403, "moved out")
        assert moved.json()["field"] == "location.site"
        _refused(await c.get("/nodes/n-south"), 403, "other site")
        _refused(await c.get("/robots/elma/scene.glb"), 403, "other robot")
        _refused(await c.post("/sims", json={"robot": "elma"}), 403, "sim scope first")


async def test_reads_can_be_made_to_need_a_token(app_with, database):
    app = app_with(reads_need_token=True)
    async with api_client(app, None) as c:
        _refused(await c.get("/nodes"), 401, "anonymous read")
        _refused(await c.get("/health"), 401, "even health")
    async with api_client(app, make_token(database, "reader", [Scope.read])) as c:
        assert (await c.get("/nodes")).status_code == 200


async def test_a_caller_over_its_rate_gets_429_with_retry_after(app_with, database):
    # one token in 20 s: however slow the machine, the third request finds none refilled
    app = app_with(rate_per_s=0.05, rate_burst=2)
    busy = make_token(database, "busy", [Scope.read])
    calm = make_token(database, "calm", [Scope.read])
    async with api_client(app, busy) as c, api_client(app, calm) as other:
        assert [(await c.get("/health")).status_code for _ in range(2)] == [200, 200]
        over = await c.get("/health")
        assert over.status_code == 429
        # 20 s for a whole request at 0.05/s, less what refilled while the test ran
        assert 10 <= int(over.headers["retry-after"]) <= 20
        assert over.headers["content-type"] == "application/problem+json"
        assert (await other.get("/health")).status_code == 200  # a bucket each


async def test_a_limited_token_finds_features_and_tags_only_in_its_nodes(app, client, database):
    for node_id in ("bldg-a.1", "bldg-b.1"):
        await create(
            client,
            id=node_id,
            name=node_id,
            lom={
                "static_features": {"features": [feature(f"urn:{node_id}:phone")]},
                "dynamic_features": {"tags": [tag(f"tag-{node_id.replace('.', '-')}")]},
            },
        )
    token = make_token(database, "a only", [Scope.read], node_prefixes=["bldg-a."])
    async with api_client(app, token) as c:
        listed = (await c.get("/features/static")).json()["items"]
        assert [f["node"] for f in listed] == ["bldg-a.1"]
        assert (await c.get("/features/static/urn:bldg-b.1:phone")).status_code == 404
        assert (await c.get("/features/static/urn:bldg-a.1:phone")).status_code == 200
        tags = (await c.get("/features/dynamic")).json()["items"]
        assert [t["node"] for t in tags] == ["bldg-a.1"]
        assert (await c.get("/features/dynamic", params={"tag": "tag-bldg-b-1"})).status_code == 404
    # the admin still sees both
    assert len((await client.get("/features/static")).json()["items"]) == 2


async def test_a_token_that_cannot_be_checked_now_is_503_not_500(app, admin_token):
    class Down:
        @contextmanager
        def read(self):
            raise OperationalError("SELECT", {}, Exception("database is locked"))
            yield

    app.state.services.tokens = TokenBook(Down(), cache_s=0)  # type: ignore[arg-type]
    async with api_client(app, admin_token) as c:
        answer = await c.get("/nodes")
    assert answer.status_code == 503
    assert answer.headers["retry-after"] == "1"
    assert answer.headers["content-type"] == "application/problem+json"


async def test_an_admin_limited_to_some_nodes_cannot_manage_tokens(app, database):
    limited = make_token(database, "site admin", [Scope.admin], sites=["north"])
    async with api_client(app, limited) as c:
        made = await c.post("/tokens", json={"name": "escape", "scopes": ["admin"]})
        _refused(made, 403, "an unlimited token minted by a limited one")
        _refused(await c.get("/tokens"), 403, "listing")
        _refused(await c.delete("/tokens/" + limited.split("_")[1]), 403, "revoking")
