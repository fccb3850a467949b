"""Every limit is a setting; hitting one is a clear problem+json and changes nothing."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import httpx
import pytest
from sqlalchemy import insert

from lom.access import Scope
from sim_bridge.seed import seed, seed_copies
from storage import orm
from storage.quotas import anonymous_key
from storage.types import utcnow
from tests.conftest import api_client, make_token
from tests.factories import create

pytestmark = pytest.mark.anyio
OCTETS = {"content-type": "application/octet-stream"}
TUS = {"Tus-Resumable": "1.0.0"}


def _problem(response: Any, status: int, field: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body = dict(response.json())
    if field is not None:
        assert body["field"] == field
    return body


@pytest.fixture
def limited(app_with, database):
    """An admin client of an app with small limits (the app is the client's ``app``)."""

    def make(**limits: Any) -> Any:
        app = app_with(**limits)
        client = api_client(app, make_token(database, "admin", [Scope.admin]))
        client.app = app
        return client

    return make


async def test_a_body_over_the_json_limit_is_refused_before_it_is_read(limited, snapshot):
    before = snapshot()
    async with limited(max_json_bytes=1024) as c:
        big = {"id": "big", "name": "x" * 2000}
        body = _problem(await c.post("/nodes", json=big), 413)
        assert "LOM_MAX_JSON_BYTES" in body["detail"]

        async def chunks():  # no Content-Length: counted as it arrives
            yield b'{"id": "big", "name": "'
            for _ in range(20):
                yield b"x" * 100
            yield b'"}'

        chunked = await c.post(
            "/nodes", content=chunks(), headers={"content-type": "application/json"}
        )
        _problem(chunked, 413)
        assert (await c.post("/nodes", json={"id": "small", "name": "ok"})).status_code == 201
    assert {r[1] for r in snapshot()["nodes"]} == {"small"} | {r[1] for r in before["nodes"]}


async def test_a_file_may_be_larger_than_a_json_body(limited):
    async with limited(max_json_bytes=1024) as c:
        await create(c, id="n1", name="N")
        stored = await c.put("/nodes/n1/files/2?name=a.bin", content=b"x" * 5000, headers=OCTETS)
        assert stored.status_code == 200, stored.text


async def test_a_page_larger_than_the_setting_names_limit(limited):
    async with limited(max_page=5) as c:
        for i in range(6):
            await create(c, id=f"p{i}", name="P")
        _problem(await c.get("/nodes", params={"limit": 6}), 422, "limit")
        _problem(await c.get("/features/static", params={"limit": 6}), 422, "limit")
        page = (await c.get("/nodes", params={"limit": 5})).json()
        assert len(page["items"]) == 5
        assert page["next_cursor"]


async def test_more_ranges_than_the_setting_get_the_whole_file(limited):
    async with limited(max_ranges=2) as c:
        await create(c, id="n1", name="N")
        await c.put("/nodes/n1/files/2?name=a.bin", content=bytes(range(100)), headers=OCTETS)
        two = await c.get("/nodes/n1/files/2", headers={"range": "bytes=0-1,10-11"})
        assert two.status_code == 206
        three = await c.get("/nodes/n1/files/2", headers={"range": "bytes=0-1,10-11,20-21"})
        assert three.status_code == 200
        assert three.content == bytes(range(100))


async def test_a_session_asking_more_than_the_slice_or_window_setting(limited, snapshot):
    async with limited(max_slice_bytes=32, max_window=4) as c:
        await create(c, id="n1", name="N")
        await c.put("/nodes/n1/files/2?name=a.bin", content=b"x" * 100, headers=OCTETS)
        before = snapshot()
        url = "/nodes/n1/files/2/sessions"
        wide = {"request": "open_to_send", "slice_size": 64}
        _problem(await c.post(url, json=wide), 422, "slice_size")
        _problem(await c.post(url, json={"request": "open_to_send", "window": 8}), 422, "window")
        assert snapshot() == before
        ok = {"request": "open_to_send", "slice_size": 32, "window": 4}
        assert (await c.post(url, json=ok)).status_code == 201


async def test_a_node_may_not_hold_more_than_its_quota(limited, snapshot):
    async with limited(node_quota_bytes=100) as c:
        await create(c, id="n1", name="N")
        put = "/nodes/n1/files/{}?name=a.bin"
        assert (await c.put(put.format(2), content=b"a" * 80, headers=OCTETS)).status_code == 200
        before = snapshot()
        over = await c.put(put.format(3), content=b"b" * 30, headers=OCTETS)
        assert "LOM_NODE_QUOTA_BYTES" in _problem(over, 413, "index")["detail"]
        tus = {**TUS, "Upload-Length": "30", "Upload-Metadata": "filename Yi5iaW4="}
        _problem(await c.post("/nodes/n1/uploads", headers=tus), 413, "index")
        assert snapshot() == before
        # replacing a file counts the new size only
        assert (await c.put(put.format(2), content=b"c" * 95, headers=OCTETS)).status_code == 200


async def test_a_token_may_hold_only_so_many_transfers_open(limited, app_with, database):
    async with limited(max_transfers_per_token=2) as c:
        await create(c, id="n1", name="N")
        await c.put("/nodes/n1/files/2?name=a.bin", content=b"x" * 100, headers=OCTETS)
        url = "/nodes/n1/files/2/sessions"
        opened = [await c.post(url, json={"request": "open_to_send"}) for _ in range(2)]
        assert [o.status_code for o in opened] == [201, 201]
        third = await c.post(url, json={"request": "open_to_send"})
        assert "LOM_MAX_TRANSFERS_PER_TOKEN" in _problem(third, 429)["detail"]
        tus = {**TUS, "Upload-Length": "3", "Upload-Metadata": "filename Yi5iaW4="}
        _problem(await c.post("/nodes/n1/uploads", headers=tus), 429)
        assert (await c.delete(opened[0].headers["location"].removeprefix("/api/v1"))).is_success
        assert (await c.post(url, json={"request": "open_to_send"})).status_code == 201


async def test_a_token_may_have_only_so_many_agents_searching(limited, database):
    async with limited(max_agent_jobs_per_token=1) as c:
        await create(c, id="n1", name="N")
        token_id = c.headers["authorization"].split("_")[1]
        now = utcnow()
        with database.write() as s:  # one still searching (this suite runs agents inline)
            s.execute(
                insert(orm.AgentJob),
                [
                    {
                        "id": "a" * 32,
                        "task": {},
                        "status": "running",
                        "budget": 10,
                        "visits": 0,
                        "trace": [],
                        "created_at": now - timedelta(seconds=1),
                        "updated_at": now,
                        "token_id": token_id,
                    }
                ],
            )
        task = {"task": "nearest", "from": "n1", "kind": "telephone"}
        refused = await c.post("/agents", json=task)
        assert "LOM_MAX_AGENT_JOBS_PER_TOKEN" in _problem(refused, 429)["detail"]
        other = make_token(database, "other", [Scope.read])
        async with api_client(c.app, other) as o:
            assert (await o.post("/agents", json=task)).status_code == 201


async def test_more_simulation_runs_than_the_setting_is_429(limited, database, app_with):
    async with limited(sim_max_runs=1) as c:
        app = c.app
        with database.write() as s:
            seed(s, app.state.services.blobs)
            seed_copies(s, app.state.services.blobs, 2)
        assert (await c.post("/sims", json={"robot": "elma"})).status_code == 201
        body = _problem(await c.post("/sims", json={"robot": "elma-2"}), 429)
        assert "LOM_SIM_MAX_RUNS" in body["detail"]


def _from(app: Any, address: str, token: str | None = None) -> Any:
    """A client of ``app`` whose requests come from ``address``."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    transport = httpx.ASGITransport(app=app, client=(address, 4321))
    return httpx.AsyncClient(
        transport=transport, base_url="http://lom.test/api/v1", headers=headers
    )


async def test_each_anonymous_address_has_its_own_small_transfer_quota(limited, snapshot):
    async with limited(anonymous_max_transfers=1, max_transfers_per_token=8) as admin:
        await create(admin, id="n1", name="N")
        await admin.put("/nodes/n1/files/2?name=a.bin", content=b"x" * 100, headers=OCTETS)
        url = "/nodes/n1/files/2/sessions"
        opening = {"request": "open_to_send"}
        async with _from(admin.app, "10.0.0.1") as one, _from(admin.app, "10.0.0.2") as two:
            first = await one.post(url, json=opening)
            assert first.status_code == 201, first.text
            before = snapshot()
            refused = _problem(await one.post(url, json=opening), 429)
            assert "LOM_ANONYMOUS_MAX_TRANSFERS" in refused["detail"]
            assert snapshot() == before
            # another address is not locked out by the first, and tokens keep their own
            assert (await two.post(url, json=opening)).status_code == 201
            assert [(await admin.post(url, json=opening)).status_code for _ in range(2)] == [
                201,
                201,
            ]
            # what an address opened is its own: another sees no such session
            mine = first.headers["location"].removeprefix("/api/v1")
            assert (await two.get(mine)).status_code == 404
            assert (await one.get(mine)).status_code == 200
            assert (await one.delete(mine)).is_success
            assert (await one.post(url, json=opening)).status_code == 201


async def test_each_anonymous_address_has_its_own_small_agent_quota(limited, database):
    async with limited(anonymous_max_agent_jobs=1) as admin:
        await create(admin, id="n1", name="N")
        now = utcnow()
        with database.write() as s:  # one of 10.0.0.1's still searching
            s.execute(
                insert(orm.AgentJob),
                [
                    {
                        "id": "b" * 32,
                        "task": {},
                        "status": "running",
                        "budget": 10,
                        "visits": 0,
                        "trace": [],
                        "created_at": now - timedelta(seconds=1),
                        "updated_at": now,
                        "token_id": anonymous_key("10.0.0.1"),
                    }
                ],
            )
        task = {"task": "nearest", "from": "n1", "kind": "telephone"}
        async with _from(admin.app, "10.0.0.1") as one, _from(admin.app, "10.0.0.2") as two:
            refused = _problem(await one.post("/agents", json=task), 429)
            assert "LOM_ANONYMOUS_MAX_AGENT_JOBS" in refused["detail"]
            assert (await two.post("/agents", json=task)).status_code == 201


async def test_each_anonymous_address_has_its_own_smaller_rate(limited):
    # one token in 20 s: however slow the machine, the third request finds none refilled
    c = limited(rate_per_s=100, anonymous_rate_per_s=0.05, anonymous_rate_burst=2)
    async with c, _from(c.app, "10.0.0.1") as one, _from(c.app, "10.0.0.2") as two:
        assert [(await one.get("/health")).status_code for _ in range(2)] == [200, 200]
        over = _problem(await one.get("/health"), 429)
        assert "LOM_ANONYMOUS_RATE_PER_S" in over["detail"]
        assert (await two.get("/health")).status_code == 200
        # a token is not an anonymous address: its rate is LOM_RATE_PER_S
        assert [(await c.get("/health")).status_code for _ in range(5)] == [200] * 5


async def test_the_json_depth_is_the_setting(limited, snapshot):
    async with limited(max_json_depth=8) as c:
        await create(c, id="n1", name="N")
        before = snapshot()
        deep = {"id": "n2", "name": "N", "lom": {"a": [[[[[[[[1]]]]]]]]}}
        refused = _problem(await c.post("/nodes", json=deep), 422, "")
        assert "LOM_MAX_JSON_DEPTH" in refused["detail"]
        assert snapshot() == before
        shallow = await c.post("/nodes", json={"id": "n3", "name": "N", "lom": {"a": [[1]]}})
        assert "LOM_MAX_JSON_DEPTH" not in shallow.text
