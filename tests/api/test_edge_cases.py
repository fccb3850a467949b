"""Inputs at the edges: validators, media types, precondition corner cases, paging."""

import pytest
from sqlalchemy.exc import IntegrityError
from starlette.requests import Request

from api.errors import integrity_error
from tests.factories import (
    artefact_body,
    block,
    create,
    device_type,
    edge,
    feature,
    node,
    nv,
    problem_fields,
    sha256,
    tag,
    unique,
    wipe,
)

pytestmark = pytest.mark.anyio
JSON = {"content-type": "application/json"}


async def test_weak_if_none_match_still_revalidates(client):
    a = await create(client)
    strong = (await client.get(f"/nodes/{a['id']}")).headers["etag"]
    for url in (f"/nodes/{a['id']}", f"/nodes/{a['id']}/lom", f"/nodes/{a['id']}/lom/adjacency"):
        response = await client.get(url, headers={"If-None-Match": f"W/{strong}"})
        assert response.status_code == 304, url


async def test_weak_if_match_never_matches(client):
    a = await create(client)
    strong = (await client.get(f"/nodes/{a['id']}")).headers["etag"]
    response = await client.patch(
        f"/nodes/{a['id']}", json={"name": "x"}, headers={"If-Match": f"W/{strong}", **JSON}
    )
    assert response.status_code == 412


async def test_if_match_on_a_missing_node_is_412(client):
    response = await client.put("/nodes/ghost", json=node("ghost"), headers={"If-Match": "*"})
    assert response.status_code == 412
    assert problem_fields(response) == ["If-Match"]


async def test_non_json_bodies_are_415(client):
    response = await client.post("/nodes", content=b"id=x", headers={"content-type": "text/plain"})
    assert response.status_code == 415
    assert response.headers["content-type"].startswith("application/problem+json")
    imported = await client.post("/import", content=b"{}", headers={"content-type": "text/csv"})
    assert imported.status_code == 415


async def test_non_integer_revision_in_a_patch_is_422(client):
    a = await create(client)
    response = await client.patch(f"/nodes/{a['id']}", json={"revision": "abc"}, headers=JSON)
    assert response.status_code == 422
    assert problem_fields(response) == ["revision"]


async def test_huge_numbers_are_out_of_range_not_a_crash(client, snapshot):
    lamp = await create(client, blocks=[block("b", nv("nviAngle", type_="SNVT_angle_deg"))])
    before = snapshot()
    response = await client.put(f"/nodes/{lamp['id']}/nv/nviAngle", json={"value": 10**400})
    assert response.status_code == 422
    assert problem_fields(response) == ["value"]
    created = await client.post(
        "/nodes",
        json=node(blocks=[block("b", nv("nviAngle", type_="SNVT_angle_deg", value=10**400))]),
    )
    assert created.status_code == 422
    spun = await client.post(
        "/nodes", json=node(lom={"localisation": {"pose": {"rotation": {"w": 1e200}}}})
    )
    assert spun.status_code == 422
    assert problem_fields(spun) == ["lom.localisation.pose.rotation"]
    assert snapshot() == before


@pytest.mark.parametrize("moment", ["2026-01-01T10:00:00", "9999-12-31T23:59:59-05:00"])
async def test_times_need_a_zone_and_a_representable_value(client, moment):
    response = await client.post("/nodes", json=node(tags=[tag(last_seen=moment)]))
    assert response.status_code == 422
    assert problem_fields(response) == ["lom.dynamic_features.tags[0].last_seen"]


async def test_times_are_kept_in_utc(client):
    a = await create(client, tags=[tag("t-zone", last_seen="2026-01-01T12:00:00+02:00")])
    assert a["lom"]["dynamic_features"]["tags"][0]["last_seen"] == "2026-01-01T10:00:00Z"


async def test_nul_characters_are_refused_everywhere(client, snapshot):
    before = snapshot()
    named = await client.post("/nodes", json=node(name="bad\u0000name"))
    assert problem_fields(named) == ["name"]
    valued = await client.post(
        "/nodes",
        json=node(blocks=[block("b", nv("nviRaw", type_="UNVT_raw", value={"k": "a\u0000b"}))]),
    )
    assert valued.status_code == 422
    listed = await client.get("/nodes", params={"site": "a\u0000b"})
    assert listed.status_code == 422
    assert problem_fields(listed) == ["site"]
    assert snapshot() == before


@pytest.mark.parametrize(
    "cursor", ["MTAwMDAwMDAwMDAwMDAwMDAwMDAwMDAwMDAwMDAwMA", "bm9kZS0x", "%%%"]
)
async def test_a_history_cursor_not_ours_is_refused_naming_it(client, cursor):
    a = await create(client)
    response = await client.get(f"/nodes/{a['id']}/history", params={"cursor": cursor})
    assert response.status_code == 422
    assert problem_fields(response) == ["cursor"]


async def test_bundle_with_a_repeated_top_level_key_is_refused(client, snapshot):
    before = snapshot()
    body = b'{"nodes": [{"id": "r-a", "name": "A"}], "nodes": [{"id": "r-b", "name": "B"}]}'
    response = await client.post("/import", content=body, headers=JSON)
    assert response.status_code == 422
    assert problem_fields(response) == ["nodes"]
    assert snapshot() == before


async def test_a_pinned_draft_artefact_cannot_be_replaced(client, snapshot):
    name = unique("dt")
    await device_type(client, name)
    await client.post(
        f"/device-types/{name}/performance-models", json=artefact_body("m", "1.0.0", b"v1")
    )
    ref = f"perf://{name}/m@1.0.0"
    await create(client, lom={"performance": {"reference": {"ref": ref, "sha256": sha256(b"v1")}}})
    before = snapshot()
    response = await client.put(
        f"/device-types/{name}/performance-models/m/versions/1.0.0",
        json=artefact_body("m", "1.0.0", b"v2"),
    )
    assert response.status_code == 409
    assert "referenced" in response.json()["detail"]
    assert snapshot() == before


async def test_a_template_may_reference_another_types_artefact_and_still_round_trip(
    client, database
):

    owner, user = "zzz-owner", "aaa-user"
    await device_type(client, owner)
    await client.post(
        f"/device-types/{owner}/performance-models", json=artefact_body("m", "1.0.0", b"shared")
    )
    await device_type(
        client,
        user,
        template={
            "performance": {
                "reference": {"ref": f"perf://{owner}/m@1.0.0", "sha256": sha256(b"shared")}
            }
        },
    )
    exported = (await client.get("/export")).json()
    wipe(database)
    response = await client.post("/import", json=exported)
    assert response.status_code == 200, response.text
    assert (await client.get("/export")).json() == exported


async def test_fast_read_ids_match_whole(client):
    response = await client.get("/nodes/abc%0A")
    assert response.status_code == 422


async def test_features_and_tags_page_with_a_cursor(client):
    await create(
        client,
        features=[feature(f"urn:page:{i}") for i in range(5)],
        tags=[tag(f"tag-page-{i}") for i in range(5)],
    )
    seen, cursor = [], None
    while True:
        params = {"limit": 2, **({"cursor": cursor} if cursor else {})}
        page = (await client.get("/features/static", params=params)).json()
        seen += [f["guid"] for f in page["items"]]
        if not (cursor := page["next_cursor"]):
            break
    assert seen == [f"urn:page:{i}" for i in range(5)]
    first = (await client.get("/features/dynamic", params={"limit": 3})).json()
    rest = (await client.get("/features/dynamic", params={"cursor": first["next_cursor"]})).json()
    assert [t["tag"] for t in first["items"] + rest["items"]] == [f"tag-page-{i}" for i in range(5)]


async def test_edges_to_a_node_being_created_in_the_same_bundle_are_fine(client):
    response = await client.post(
        "/import", json={"nodes": [node("late-a", edges=[edge("late-b")]), node("late-b")]}
    )
    assert response.status_code == 200


async def test_a_concurrent_constraint_violation_is_a_named_409():
    request = Request({"type": "http", "method": "POST", "path": "/api/v1/nodes", "headers": []})
    exc = IntegrityError("INSERT", {}, Exception("UNIQUE constraint failed: nodes.id"))
    response = await integrity_error(request, exc)
    assert response.status_code == 409
    assert b'"field": "id"' in response.body
