"""POST /values: each item applied or refused on its own, by the scope its direction needs."""

from datetime import UTC, datetime, timedelta

import pytest

from lom.access import Scope
from tests.conftest import api_client, make_token
from tests.factories import block, create, nv, problem_fields

pytestmark = pytest.mark.anyio
ON = {"value": 100.0, "state": 1}


async def _lamp(client, **fields):
    return await create(
        client, blocks=[block("lamp", nv("nviLamp"), nv("nvoLampFb", "out"))], **fields
    )


async def test_good_items_are_applied_and_bad_ones_answered_by_index(client, snapshot):
    lamp = await _lamp(client)
    future = (datetime.now(UTC) + timedelta(hours=1)).isoformat()
    answer = await client.post(
        "/values",
        json=[
            {"node": lamp["id"], "nv": "nviLamp", "value": ON},
            "not an item",
            {"node": lamp["id"], "nv": "nvoLampFb", "value": {"value": 50.3, "state": 1}},
            {"node": lamp["id"], "nv": "nviLamp", "value": ON, "t": future},
            {"node": lamp["id"], "value": ON},
            {"node": lamp["id"], "nv": "nviLamp", "value": ON, "t": "yesterday"},
        ],
    )
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert body["applied"] == 2
    assert [(r["index"], r["field"]) for r in body["refused"]] == [
        (1, "[1]"),
        (3, "[3].t"),
        (4, "[4].nv"),
        (5, "[5].t"),
    ]
    read = await client.get(f"/nodes/{lamp['id']}/nv/nvoLampFb")
    assert read.json()["value"] == {"value": 50.5, "state": 1}
    assert read.headers["etag"] == f'"{body["etags"][lamp["id"]]}"'


async def test_inputs_need_write_and_outputs_need_report(app, client, database):
    lamp = await _lamp(client)
    items = [
        {"node": lamp["id"], "nv": "nviLamp", "value": ON},
        {"node": lamp["id"], "nv": "nvoLampFb", "value": ON},
    ]
    for scopes, applied, refused in (
        ([Scope.write], 1, [(1, 409)]),
        ([Scope.report], 1, [(0, 403)]),
        ([Scope.write, Scope.report], 2, []),
    ):
        async with api_client(app, make_token(database, "t", scopes)) as c:
            answer = await c.post("/values", json=items)
        assert answer.status_code == 200, answer.text
        assert answer.json()["applied"] == applied
        assert [(r["index"], r["status"]) for r in answer.json()["refused"]] == refused
    async with api_client(app, make_token(database, "reader", [Scope.read])) as c:
        refused = await c.post("/values", json=items)
    assert refused.status_code == 403
    assert "report" in refused.json()["detail"]


async def test_a_batch_over_the_limit_is_refused_whole(app_with, admin_token, snapshot):
    app = app_with(values_max_batch=3)
    async with api_client(app, admin_token) as c:
        before = snapshot()
        answer = await c.post("/values", json=[{"node": "x", "nv": "y", "value": 1}] * 4)
    assert answer.status_code == 422
    assert problem_fields(answer) == ["[3]"]
    assert snapshot() == before


async def test_etags_and_304s_follow_the_values(client):
    lamp = await _lamp(client)
    first = await client.get(f"/nodes/{lamp['id']}")
    tag = first.headers["etag"]
    assert (
        await client.get(f"/nodes/{lamp['id']}", headers={"if-none-match": tag})
    ).status_code == 304
    await client.post("/values", json=[{"node": lamp["id"], "nv": "nviLamp", "value": ON}])
    moved = await client.get(f"/nodes/{lamp['id']}", headers={"if-none-match": tag})
    assert moved.status_code == 200
    assert moved.headers["etag"] != tag
    shown = {
        v["name"]: v["value"]
        for b in moved.json()["lom"]["control"]["blocks"]
        for v in b["network_variables"]
    }
    assert shown["nviLamp"] == ON
    lom = await client.get(f"/nodes/{lamp['id']}/lom")
    assert lom.headers["etag"] == moved.headers["etag"]
    assert lom.json() == moved.json()["lom"]
    again = await client.get(
        f"/nodes/{lamp['id']}", headers={"if-none-match": moved.headers["etag"]}
    )
    assert again.status_code == 304
